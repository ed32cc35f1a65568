"""avsim: a simulator and synthetic-data generator for audio-visual pedestrian awareness.

``import avsim`` needs only numpy; each sensor's heavy dependency is imported by its adapter.
"""

__version__ = "0.1.0"


def _plain_checkout() -> None:
    """Run from a checkout that is not installed, ``avsim.train``, ``avsim.scenes`` and ``avsim.footsteps``
    (mapped from the top-level ``train/``, ``scenes/`` and ``footsteps/`` when installed) are those folders."""
    import importlib.util
    from pathlib import Path

    root = Path(__file__).resolve().parent.parent
    if importlib.util.find_spec("avsim.train") is None and (root / "train" / "__init__.py").is_file():
        __path__.append(str(root))  # type: ignore[name-defined]  # the package's own search path


_plain_checkout()


def open(path):
    """Open a dataset folder: ``avsim.open(DIR).sessions[0].samples``. See :mod:`avsim.dataset`."""
    from .dataset import open as _open

    return _open(path)


def generate_dataset(out, *, people: int = 9, minutes: float = 6.0, seed: int | None = None, scene="pedaware-lab",
             values: dict | None = None, concurrent: int = 1, workers: int = 1, overwrite: bool = False,
             resume: bool = False, progress: bool = False) -> dict:
    """Write a dataset into folder ``out``, as ``avsim generate`` does; returns its manifest (dataset.json).
    (Not named ``generate``: that is the module :mod:`avsim.generate`, which holds the steps.)

    scene : a preset name, a TOML path, or an :class:`avsim.config.SceneSpec` (``avsim.config.load_scene``);
    values : ``{"section.field": value}`` with Python values (numbers, strings, lists or distribution
        tables such as ``{"uniform": [0.3, 0.9]}``), applied to the scene like ``--set``;
    seed : None draws one (written into the manifest); the same seed writes the same bytes.
    Bad arguments raise :class:`avsim.config.ConfigError` naming the parameter before anything is written.
    """
    from .config import SceneSpec, load_scene
    from .generate import generate as _generate
    from .generate import make_request

    spec = scene if isinstance(scene, SceneSpec) else load_scene(str(scene))
    if values:
        spec = spec.with_values(dict(values))
    req = make_request(out, people, minutes, seed, spec, (), concurrent, workers)
    args = ", ".join(f"{k}={v!r}" for k, v in (("people", people), ("minutes", minutes), ("seed", req.seed),
                                                ("scene", spec.name), ("values", values or {})))
    return _generate(req, overwrite=overwrite, resume=resume, command=f"avsim.generate_dataset({str(out)!r}, {args})",
                     progress=progress)
