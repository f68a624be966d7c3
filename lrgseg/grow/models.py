"""The bundled networks, where their files are, and loading a network onto a device (once per process)."""

from __future__ import annotations

import functools
from importlib import resources
from pathlib import Path

from lrgseg.errors import LrgsegError

#: Names ``model=`` accepts besides a file: the networks shipped in the package.  Each file carries
#: its own settings (normal block, fill-in and join sizes); ``lrgseg models`` lists them, and
#: lrgseg/models/MODEL_CARD.md says what each is for.
BUNDLED_MODELS = {"default": "lrgnet-default.pt", "rgbd": "lrgnet-rgbd.pt", "rooms": "lrgnet-rooms.pt"}

DEVICES = ("auto", "cpu", "cuda")


def bundled_model_path(name: str = "default") -> Path:
    """The file of the bundled network ``name`` inside the package."""
    return Path(str(resources.files("lrgseg") / "models" / BUNDLED_MODELS[name]))


def check_device(device: str) -> str:
    """Refuse a device name torch would not understand here, before any work is done."""
    if device not in DEVICES and not device.startswith("cuda:"):
        raise LrgsegError(f"device {device!r}: unknown; use auto, cpu, cuda or cuda:N", param="device")
    if device.startswith("cuda"):
        import torch

        if not torch.cuda.is_available():
            raise LrgsegError(
                f"device {device!r}: no CUDA device is available to PyTorch here "
                f"(torch {torch.__version__}); use 'auto' or 'cpu'",
                param="device",
            )
    return device


def resolve_device(device: str):
    """``auto`` -> CUDA when present, else CPU, as a ``torch.device``."""
    import torch

    check_device(device)
    if device == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    return torch.device(device)


def model_file(model: str | Path | None = None, param: str = "model") -> Path:
    """The checkpoint file ``model`` names: a name of :data:`BUNDLED_MODELS` (``None``: ``default``) or a
    path; errors name the parameter ``param`` that gave it (``init`` for a fine-tuning start)."""
    name = "default" if model is None else str(model)
    if name not in BUNDLED_MODELS:
        path = Path(model)
        if path.is_dir() and (path / "model.pt").is_file():  # a run folder of lrgseg train
            path = path / "model.pt"
        if not path.is_file():
            hint = f" (bundled: {', '.join(BUNDLED_MODELS)})" if not path.suffix else ""
            raise LrgsegError(f"{param} {str(model)!r}: no such file{hint}", param=param)
        return path.resolve()
    path = bundled_model_path(name)
    if not path.is_file():
        raise LrgsegError(f"the bundled model {path.name} is missing from this installation; name a file", param=param)
    return path.resolve()


@functools.lru_cache(maxsize=4)
def _load(path: str, device: str):
    from lrgseg.grow.network import load_checkpoint

    return load_checkpoint(path, device)


def check_model(model: str | Path | None = None, param: str = "model") -> None:
    """Refuse a ``model`` that names no checkpoint, or a file that is not one, before any input is read
    (a checkpoint of the user's is loaded once here; the bundled ones are trusted)."""
    path = model_file(model, param)
    if str(model) not in BUNDLED_MODELS and model is not None:
        _load(str(path), "cpu")


def load_model(model: str | Path | None = None, device: str = "auto"):
    """The checkpoint ``model`` (see :func:`model_file`) on the resolved device, cached per process."""
    dev = resolve_device(device)
    return _load(str(model_file(model)), str(dev)), dev
