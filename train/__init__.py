"""The audio-visual student (packaged as avsim.train): AV-PedAware, its baselines, training, evaluation.

Modules: ``data`` (torch Dataset over avsim samples, feature cache), ``models`` (AV-PedAware, VisualNet,
AudioNet, SpectrogramNet, VSSDL-style), ``losses`` (L = Lr + λ1·Ld + λ2·Ls), ``metrics`` (3D rotated
IoU, precision–recall AP, the released code's rate above IoU; numpy only), ``loop`` (training,
checkpoints), ``evaluate`` (light/dark × in/out of view), ``cli`` (``avsim train`` / ``avsim eval``),
``settings`` (``--settings cpu|paper|tiny``), ``stats`` (intervals over seeds × a cluster bootstrap, the
"holds / not shown" rule; numpy only), ``scores`` (per-sample scores kept for intervals),
``experiments.paper_tables`` (Tables I–III on simulated data with intervals). Needs the ``train`` extra
(torch) except ``metrics``, ``stats`` and ``scores``.
"""

import sys as _sys

if "mujoco" in _sys.modules and "torch" not in _sys.modules and "triton" not in _sys.modules:
    # torch imports triton (which carries its own LLVM) on first use; doing so after Mesa's llvmpipe
    # has rendered in this process segfaults. Nothing here needs triton, so keep it out.
    _sys.modules["triton"] = None  # type: ignore[assignment]  # None: "not importable", by design
