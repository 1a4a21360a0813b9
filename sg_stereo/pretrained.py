"""The shipped default model: where it lives and how it is found.

The repository ships one trained model as a ``save_pretrained`` directory, ``pretrained/<DEFAULT_MODEL_NAME>/``
(safetensors weights, ``config.json`` and a model card with its training command and metrics).
:func:`sg_stereo.predict`, :class:`sg_stereo.StereoPredictor` and ``pipeline("stereo-matching")`` use it
when no model is given.

It is found, in this order:

1. the directory named by the environment variable ``SG_STEREO_DEFAULT_MODEL`` (any ``save_pretrained``
   directory or Hub id);
2. ``pretrained/<DEFAULT_MODEL_NAME>`` beside the package, which exists in a clone of the repository
   (and an editable install from it); a wheel does not carry it.

When neither exists, :func:`default_model_path` raises a ``FileNotFoundError`` that says how to get it.
"""

from __future__ import annotations

import os
import re
from pathlib import Path

__all__ = ["DEFAULT_MODEL_ENV", "DEFAULT_MODEL_NAME", "HUB_ID", "default_model_path", "looks_like_hub_id",
           "shipped_model_dir"]

#: A Hub repo id: ``user/name``.
HUB_ID = re.compile(r"[A-Za-z0-9][\w.-]*/[\w.-]+")


def looks_like_hub_id(text) -> bool:
    """Whether ``text`` names a Hub repo (``user/name``) rather than a local path: it has that form, nothing
    exists at that path, and ``user`` is no local folder (``outputs/run`` beside an ``outputs/`` folder is a
    local path that does not exist yet). The one rule every loader, the model card and the commands follow."""
    if not text:
        return False
    text = os.fspath(text)
    if not HUB_ID.fullmatch(text):
        return False
    path = Path(text)
    return not path.exists() and not path.parent.is_dir()

#: Name of the shipped model's directory under ``pretrained/``.
DEFAULT_MODEL_NAME = "sg-stereo-synthetic"
#: Environment variable that overrides the default model (a directory or a Hub id).
DEFAULT_MODEL_ENV = "SG_STEREO_DEFAULT_MODEL"

_REQUIRED_FILES = ("config.json", "model.safetensors")


def shipped_model_dir() -> Path:
    """Where the shipped model lives in a clone of the repository: ``<repo>/pretrained/<DEFAULT_MODEL_NAME>``
    (it may not exist, e.g. for a wheel install)."""
    return Path(__file__).resolve().parent.parent / "pretrained" / DEFAULT_MODEL_NAME


def default_model_path() -> str:
    """The default model's location as a string for ``from_pretrained``.

    Raises:
        FileNotFoundError: ``SG_STEREO_DEFAULT_MODEL`` names a missing local path, or it is unset and the
            shipped directory is missing or incomplete; the message says how to get a model.
    """
    override = os.environ.get(DEFAULT_MODEL_ENV, "").strip()
    if override:
        path = Path(override).expanduser()
        looks_local = path.is_absolute() or override.startswith(".") or path.exists() or override.count("/") != 1
        if looks_local and not (path / "config.json").is_file():
            raise FileNotFoundError(
                f"{DEFAULT_MODEL_ENV}={override!r} is not a save_pretrained directory (no config.json there); "
                f"unset it to use the shipped model, or point it at a model directory"
            )
        return str(path) if looks_local else override
    shipped = shipped_model_dir()
    missing = [name for name in _REQUIRED_FILES if not (shipped / name).is_file()]
    if missing:
        raise FileNotFoundError(
            f"no model given and the shipped default model is not installed (pretrained/{DEFAULT_MODEL_NAME} is "
            f"missing {', '.join(missing)}); it ships in the repository, not in the wheel. Either pass a model "
            f"(predict(left, right, model='path/to/save_pretrained_dir')), install from a clone of the repository "
            f"(pip install -e .), or set {DEFAULT_MODEL_ENV} to a model directory"
        )
    return str(shipped)
