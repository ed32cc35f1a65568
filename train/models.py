"""The student networks: AV-PedAware (paper §III) and the baselines of its §IV.

Inputs (a batch dict, see :mod:`avsim.train.data`):

* ``spec``  : (B, M, F, T) float — M microphones' log-mel spectrograms (F mel rows = height, T frames
  = width), resized to the configured size (the paper: 256 × 256), normalised per sample.
* ``image`` : (B, 3, H, W) float — ImageNet-normalised RGB; or ``feat`` : (B, C, h, w) — the frozen
  backbone's cached output for that image (then the backbone is not run).

Outputs (a dict): ``box`` (B, 7) — x, y, z, l, w, h (m, LIDAR frame), yaw (rad) (with ``box_scale`` the
head's outputs are standardised values, mapped back here); ``d_logit`` (B,) —
logit of D̂, the in-view confidence (None for models without a visual branch); ``seg`` (B, 2, S, S)
— segmentation logits (None without the auxiliary head); ``score_logit`` (B,) — logit of the box's
confidence used to rank predictions for AP (a small head on the *detached* final feature, so it does
not change what the paper's network learns; see :mod:`avsim.train.losses`).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from pathlib import Path

import torch
import torch.nn.functional as F
from torch import nn

from avsim.config import ConfigError

MODELS = ("avpedaware", "visualnet", "audionet", "spectrogramnet", "vssdl")
BACKBONES = {"resnet50": 2048, "resnet18": 512, "smallcnn": 256}
#: Backbones torchvision has ImageNet weights for (``smallcnn`` is ours: from scratch or a weights file).
TORCHVISION_BACKBONES = ("resnet50", "resnet18")


@dataclass
class ModelConfig:
    """Everything needed to rebuild a model (stored in every checkpoint)."""

    name: str = "avpedaware"
    mics: tuple[int, ...] = ()                   # mics used (SpectrogramNet: (0,)); () = every mic of the
    #                                              training data (train() resolves it before building)
    gcc: bool = False                            # opt-in, not the paper's: + GCC-PHAT channel per mic pair
    spec_size: tuple[int, int] = (256, 256)      # (mel rows, frames) after resizing
    image_size: tuple[int, int] = (256, 256)     # (H, W) network input
    kernels: int = 16                             # filters per time / frequency kernel scale
    scales: tuple[int, ...] = (3, 5)             # kernel extents of the multi-scale time/freq convs
    # BatchNorm after each time/frequency conv (the paper does not say; without it the branch sits at
    # the mean predictor for epochs: the inter-mic level cue is ~5 % of the input's spread)
    audio_bn: bool = True
    feature_dim: int = 512
    dropout: float = 0.3
    backbone: str = "resnet50"
    backbone_weights: str = "imagenet"           # "imagenet" | "none" | a path to a state dict
    finetune_backbone: bool = False
    backbone_seed: int = 0                       # initialisation of a random ("none") backbone
    visual_channels: int = 32                    # the extra conv after the backbone
    attention: bool = True                       # D̂-weighted fusion (False: concatenate + FC)
    seg: bool = True                             # auxiliary audio segmentation head
    seg_size: int = 256                          # output resolution of the segmentation head (px)
    seg_upsample: str = "nearest"                # "nearest" (released code) | "bilinear"
    seg_channels: tuple[int, int, int] = (32, 64, 64)
    # standardised box regression (``box_loss = "scaled"``): the box head predicts (box - box_mean) /
    # box_scale, per value, from the training targets' mean and spread; () = raw metres and radians
    box_mean: tuple[float, ...] = ()
    box_scale: tuple[float, ...] = ()

    def __post_init__(self):
        if self.name not in MODELS:
            raise ConfigError(f"model: {self.name!r} is not one of {', '.join(MODELS)}")
        if self.backbone not in BACKBONES:
            raise ConfigError(f"backbone: {self.backbone!r} is not one of {', '.join(BACKBONES)}")
        if self.seg_upsample not in ("nearest", "bilinear"):
            raise ConfigError(f"seg_upsample: {self.seg_upsample!r} is not nearest or bilinear")
        if not 8 <= int(self.seg_size) <= 1024:
            raise ConfigError(f"seg_size: {self.seg_size} px is outside 8 … 1024")
        for k in self.scales:
            if k > min(self.spec_size):
                raise ConfigError(f"scales: kernel extent {k} exceeds spec_size {self.spec_size}")
        self.mics = tuple(int(m) for m in self.mics)
        self.spec_size = tuple(int(v) for v in self.spec_size)
        self.image_size = tuple(int(v) for v in self.image_size)
        self.scales = tuple(int(v) for v in self.scales)
        self.seg_channels = tuple(int(v) for v in self.seg_channels)
        self.box_mean = tuple(float(v) for v in self.box_mean)
        self.box_scale = tuple(float(v) for v in self.box_scale)
        if (self.box_mean or self.box_scale) and not (len(self.box_mean) == len(self.box_scale) == 7
                                                      and min(self.box_scale) > 0):
            raise ConfigError(f"box_mean, box_scale: 7 values each with every scale > 0 (or both empty), "
                              f"got {list(self.box_mean)} and {list(self.box_scale)}")

    @property
    def in_channels(self) -> int:
        """Audio input channels: one log-mel per mic, plus one GCC-PHAT map per mic pair with ``gcc``."""
        m = len(self.mics)
        return m + (m * (m - 1) // 2 if self.gcc else 0)

    @property
    def uses_audio(self) -> bool:
        return self.name != "visualnet"

    @property
    def uses_image(self) -> bool:
        return self.name in ("avpedaware", "visualnet")

    @property
    def uses_seg(self) -> bool:
        return self.seg and self.name in ("avpedaware", "vssdl")

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> ModelConfig:
        names = {f.name for f in dataclasses.fields(cls)}
        d = {"audio_bn": False, **d}  # checkpoints from before audio_bn had none
        return cls(**{k: (tuple(v) if isinstance(v, list) else v)  # type: ignore[arg-type]
                      for k, v in d.items() if k in names})


def paper_defaults(name: str, **overrides) -> ModelConfig:
    """The §IV setting of each method: SpectrogramNet uses one mic, AudioNet/SpectrogramNet no seg."""
    base: dict[str, object] = {"name": name}
    if name == "spectrogramnet":
        base.update(mics=(0,), seg=False)
    if name in ("audionet", "visualnet"):
        base.update(seg=False)
    base.update(overrides)
    return ModelConfig(**base)  # type: ignore[arg-type]  # the fields' types are checked in __post_init__


# ----------------------------------------------------------------------------------------------
# Backbone and its weights

class WeightsUnavailable(ConfigError):
    """Pretrained weights were requested but cannot be had (offline, no cached copy)."""


def _torchvision_backbone(name: str):
    import torchvision

    ctor = {"resnet50": torchvision.models.resnet50, "resnet18": torchvision.models.resnet18}[name]
    wenum = {"resnet50": torchvision.models.ResNet50_Weights.IMAGENET1K_V1,
             "resnet18": torchvision.models.ResNet18_Weights.IMAGENET1K_V1}[name]
    return ctor, wenum


def load_backbone_state(name: str, weights: str) -> dict | None:
    """The backbone's state dict: torchvision's ImageNet weights, a file, or None ("none")."""
    if weights in ("none", "", None):
        return None
    if weights == "imagenet" and name not in TORCHVISION_BACKBONES:
        raise ConfigError(f"backbone weights: {name} has no ImageNet weights; train it from scratch "
                          f"(--backbone-weights none --finetune-backbone) or pass --weights PATH")
    if weights != "imagenet":
        path = Path(weights)
        if not path.is_file():
            raise ConfigError(f"--weights: {path} is not a file")
        try:
            state = torch.load(path, map_location="cpu", weights_only=True)
        except Exception as exc:
            raise ConfigError(f"--weights: cannot read {path} as a torch state dict ({exc})") from None
        if isinstance(state, dict) and "state_dict" in state and isinstance(state["state_dict"], dict):
            state = state["state_dict"]
        return state
    _, wenum = _torchvision_backbone(name)
    try:
        return torch.hub.load_state_dict_from_url(wenum.url, progress=False, check_hash=False)
    except Exception as exc:
        hub = Path(torch.hub.get_dir()) / "checkpoints" / Path(wenum.url).name
        raise WeightsUnavailable(
            f"backbone weights: cannot get torchvision's {name} ImageNet weights ({type(exc).__name__}: "
            f"{exc}). This machine may be offline. Either put the file at {hub} (or pass --weights "
            f"PATH to a {name} state dict), train the backbone from scratch with --backbone-weights none "
            f"(add --finetune-backbone so it learns), or use the lighter --backbone resnet18 for CPU work."
        ) from None


def small_cnn() -> nn.Sequential:
    """``smallcnn``: five stride-2 stages of two 3×3 conv + BatchNorm + ReLU (32, 48, 64, 128, 256
    channels): (B, 3, H, W) → (B, 256, H/32, W/32), ≈ 1.3 M parameters, ~1/5 of ResNet18's multiply-adds
    at the same input size — a backbone that trains from scratch on 2 CPU cores."""
    layers, c_in = [], 3
    for c in (32, 48, 64, 128, 256):
        layers += [nn.Conv2d(c_in, c, 3, stride=2, padding=1, bias=False), nn.BatchNorm2d(c), nn.ReLU(inplace=True),
                   nn.Conv2d(c, c, 3, padding=1, bias=False), nn.BatchNorm2d(c), nn.ReLU(inplace=True)]
        c_in = c
    return nn.Sequential(*layers)


class Backbone(nn.Module):
    """A ResNet truncated before its average pool, or :func:`small_cnn`: (B, 3, H, W) → (B, C, H/32, W/32)."""

    def __init__(self, name: str = "resnet50", weights: str = "imagenet", trainable: bool = False,
                 seed: int = 0):
        super().__init__()
        with torch.random.fork_rng(devices=[]):  # a random backbone depends on ``seed`` only
            torch.manual_seed(seed)
            if name in TORCHVISION_BACKBONES:
                net = _torchvision_backbone(name)[0](weights=None)
                body = nn.Sequential(*list(net.children())[:-2])
            else:
                net = body = small_cnn()
        state = load_backbone_state(name, weights)
        if state is not None:
            if name not in TORCHVISION_BACKBONES:  # a file saved from Backbone.body.state_dict()
                state = {k.removeprefix("body."): v for k, v in state.items()}
            missing, _unexpected = net.load_state_dict(state, strict=False)
            bad = [k for k in missing if not k.startswith("fc.")]
            if bad:
                raise ConfigError(f"backbone weights: {len(bad)} {name} tensors missing (e.g. {bad[0]})")
        self.body = body
        self.channels = BACKBONES[name]
        self.trainable = trainable
        for p in self.body.parameters():
            p.requires_grad_(trainable)

    def train(self, mode: bool = True):
        super().train(mode)
        if not self.trainable:  # a frozen backbone keeps its BatchNorm statistics
            self.body.eval()
        return self

    def fingerprint(self) -> str:
        """sha256 (first 16 hex digits) of the weights and buffers: keys the feature cache."""
        import hashlib

        h = hashlib.sha256()
        for k, v in self.body.state_dict().items():
            h.update(k.encode())
            h.update(v.detach().cpu().contiguous().numpy().tobytes())
        return h.hexdigest()[:16]

    def forward(self, x):
        if self.trainable:
            return self.body(x)
        with torch.no_grad():
            return self.body(x)


# ----------------------------------------------------------------------------------------------
# Branches

class AudioBranch(nn.Module):
    """Multi-scale "time" kernels (k × full width) and "frequency" kernels (full height × k) over the
    stacked spectrograms (M channels), each + BatchNorm (``audio_bn``) + ReLU, concatenated, then one
    FC: (B, M, F, T) → (B, feature_dim)."""

    def __init__(self, cfg: ModelConfig):
        super().__init__()
        m = cfg.in_channels
        fh, tw = cfg.spec_size
        self.time = nn.ModuleList(nn.Conv2d(m, cfg.kernels, (k, tw)) for k in cfg.scales)
        self.freq = nn.ModuleList(nn.Conv2d(m, cfg.kernels, (fh, k)) for k in cfg.scales)
        self.bns = nn.ModuleList((nn.BatchNorm2d(cfg.kernels) if cfg.audio_bn else nn.Identity())
                                 for _ in range(2 * len(cfg.scales)))
        n = cfg.kernels * sum((fh - k + 1) + (tw - k + 1) for k in cfg.scales)
        self.drop = nn.Dropout(cfg.dropout)
        self.fc = nn.Linear(n, cfg.feature_dim)

    def forward(self, x):
        b = x.shape[0]
        parts = [F.relu(bn(c(x))).reshape(b, -1) for c, bn in zip((*self.time, *self.freq), self.bns)]
        return F.relu(self.fc(self.drop(torch.cat(parts, 1))))


class VisualBranch(nn.Module):
    """Backbone (or its cached output) → extra 3×3 conv → FC: → (B, feature_dim)."""

    def __init__(self, cfg: ModelConfig, backbone: Backbone | None = None):
        super().__init__()
        self.backbone = backbone if backbone is not None else Backbone(
            cfg.backbone, cfg.backbone_weights, cfg.finetune_backbone, cfg.backbone_seed)
        h, w = math.ceil(cfg.image_size[0] / 32), math.ceil(cfg.image_size[1] / 32)
        self.conv = nn.Conv2d(BACKBONES[cfg.backbone], cfg.visual_channels, 3, padding=1)
        self.fc = nn.Linear(cfg.visual_channels * h * w, cfg.feature_dim)

    def forward(self, batch):
        feat = batch["feat"] if "feat" in batch else self.backbone(batch["image"])
        y = F.relu(self.conv(feat))
        return F.relu(self.fc(y.reshape(y.shape[0], -1)))


class VSSDLAudio(nn.Module):
    """A VSSDL-style deeper audio network: 7 conv (3×3, BN, ReLU; pooling after 2, 4, 6, 7) + 4 FC."""

    def __init__(self, cfg: ModelConfig):
        super().__init__()
        chans = [cfg.in_channels, 32, 32, 64, 64, 128, 128, 256]
        layers = []
        for i in range(7):
            layers += [nn.Conv2d(chans[i], chans[i + 1], 3, padding=1), nn.BatchNorm2d(chans[i + 1]),
                       nn.ReLU(inplace=True)]
            if i in (1, 3, 5):
                layers.append(nn.MaxPool2d(2))
        layers.append(nn.AdaptiveAvgPool2d((4, 4)))
        self.conv = nn.Sequential(*layers)
        d = cfg.feature_dim
        self.fc = nn.Sequential(nn.Flatten(), nn.Linear(256 * 16, 1024), nn.ReLU(inplace=True),
                                nn.Dropout(cfg.dropout), nn.Linear(1024, 1024), nn.ReLU(inplace=True),
                                nn.Linear(1024, d), nn.ReLU(inplace=True), nn.Linear(d, d), nn.ReLU())

    def forward(self, x):
        return self.fc(self.conv(x))


class SegHead(nn.Module):
    """Audio feature → FC → 1×32×32 → three (3×3 conv + BN + ReLU + upsample) stages → the three
    stages' maps upsampled to ``seg_size`` and stacked → 1×1 conv, 2 classes: (B, 2, S, S) logits.

    The paper restores the image size (256, i.e. ×2 per stage); other sizes spread the upsampling
    geometrically over the stages (e.g. 64 px: 40, 51, 64)."""

    def __init__(self, cfg: ModelConfig):
        super().__init__()
        c1, c2, c3 = cfg.seg_channels
        self.fc = nn.Linear(cfg.feature_dim, 32 * 32)
        self.convs = nn.ModuleList([nn.Conv2d(1, c1, 3, padding=1), nn.Conv2d(c1, c2, 3, padding=1),
                                    nn.Conv2d(c2, c3, 3, padding=1)])
        self.bns = nn.ModuleList([nn.BatchNorm2d(c) for c in (c1, c2, c3)])
        r = (cfg.seg_size / 32) ** (1 / 3)
        self.sizes = [round(32 * r ** (i + 1)) for i in range(2)] + [int(cfg.seg_size)]
        self.mode = cfg.seg_upsample
        self.out = nn.Conv2d(c1 + c2 + c3, 2, 1)

    def _up(self, x, size):
        if x.shape[-1] == size:
            return x
        kw = {"align_corners": False} if self.mode == "bilinear" else {}
        return F.interpolate(x, size=(size, size), mode=self.mode, **kw)

    def forward(self, a):
        x = F.relu(self.fc(a)).reshape(-1, 1, 32, 32)
        maps = []
        for conv, bn, size in zip(self.convs, self.bns, self.sizes):
            x = self._up(bn(F.relu(conv(x))), size)
            maps.append(x)
        top = self.sizes[-1]
        return self.out(torch.cat([self._up(m, top) for m in maps], 1))


def _mlp(d_in: int, d_out: int, dropout: float) -> nn.Sequential:
    return nn.Sequential(nn.Linear(d_in, 256), nn.ReLU(inplace=True), nn.Linear(256, 128),
                         nn.ReLU(inplace=True), nn.Dropout(dropout), nn.Linear(128, d_out))


# ----------------------------------------------------------------------------------------------
# The networks

class Student(nn.Module):
    """One class for all five methods; ``cfg.name`` picks the branches:

    * ``avpedaware`` — audio branch + visual branch; D̂ = σ(detection head(visual feature));
      fused = (1 − D̂)·audio + D̂·visual (the paper: D̂ weights the stacked [audio; visual] features,
      summed over the stack); ``attention=False`` concatenates them and maps back with one FC;
      7-value box head on the fused feature; segmentation head on the audio feature (``seg``).
    * ``visualnet`` — visual branch + box head (+ detection head for D̂).
    * ``audionet`` / ``spectrogramnet`` — audio branch (every mic / 1 mic) + box head.
    * ``vssdl`` — the deeper audio net + box head + segmentation head (``seg``).
    """

    def __init__(self, cfg: ModelConfig, backbone: Backbone | None = None):
        super().__init__()
        self.cfg = cfg
        d = cfg.feature_dim
        self.audio: nn.Module | None = None
        self.visual: VisualBranch | None = None
        if cfg.name == "vssdl":
            self.audio = VSSDLAudio(cfg)
        elif cfg.uses_audio:
            self.audio = AudioBranch(cfg)
        if cfg.uses_image:
            self.visual = VisualBranch(cfg, backbone)
            self.detect = _mlp(d, 1, cfg.dropout)
        if cfg.name == "avpedaware" and not cfg.attention:
            self.fuse = nn.Sequential(nn.Linear(2 * d, d), nn.ReLU(inplace=True))
        self.box = _mlp(d, 7, cfg.dropout)
        if cfg.box_scale:  # not in the state dict: the config carries them
            self.register_buffer("box_mean", torch.tensor(cfg.box_mean), persistent=False)
            self.register_buffer("box_scale", torch.tensor(cfg.box_scale), persistent=False)
        else:
            self.box_mean = self.box_scale = None
        self.score = nn.Sequential(nn.Linear(d, 64), nn.ReLU(inplace=True), nn.Linear(64, 1))
        self.seg = SegHead(cfg) if cfg.uses_seg else None

    def forward(self, batch: dict) -> dict:
        a = self.audio(batch["spec"]) if self.audio is not None else None
        v = self.visual(batch) if self.visual is not None else None
        d_logit = self.detect(v).squeeze(1) if v is not None else None
        if a is not None and v is not None and d_logit is not None:
            if self.cfg.attention:
                dh = torch.sigmoid(d_logit)[:, None]
                f = (1 - dh) * a + dh * v
            else:
                f = self.fuse(torch.cat([a, v], 1))
        else:
            f = a if a is not None else v
        box = self.box(f)
        if self.box_scale is not None:
            box = self.box_mean + self.box_scale * box
        return {"box": box, "d_logit": d_logit,
                "seg": self.seg(a) if self.seg is not None else None,
                "score_logit": self.score(f.detach()).squeeze(1)}


def build_model(cfg: ModelConfig, backbone: Backbone | None = None) -> Student:
    """A student network for ``cfg`` (loads the backbone's weights when it has a visual branch).
    ``cfg.mics`` must name the mics (``avsim.train.train`` fills an empty one from the training data)."""
    if cfg.uses_audio and not cfg.mics:
        raise ConfigError("mics: empty; name the mics the audio branch reads (training fills it with every "
                          "mic of the training data)")
    return Student(cfg, backbone)


def trainable_parameters(model: nn.Module):
    return [p for p in model.parameters() if p.requires_grad]


__all__ = [
    "MODELS",
    "Backbone",
    "ModelConfig",
    "Student",
    "WeightsUnavailable",
    "build_model",
    "load_backbone_state",
    "paper_defaults",
]
