"""Register sg_stereo with transformers when transformers needs it, so that ``import sg_stereo`` stays light.

``import sg_stereo`` imports neither torch nor transformers (the command line's help answers at once, and
``sg_stereo.configuration_sg`` loads no network). What transformers must know is registered the moment the
transformers module that looks it up is imported:

* ``transformers.models.auto.configuration_auto`` (``AutoConfig``): :mod:`sg_stereo.configuration_sg`, which
  registers ``SGConfig`` (model type ``"sg-stereo"``);
* ``transformers.models.auto.modeling_auto`` (``AutoModel``): :mod:`sg_stereo.modeling_sg`, which registers
  ``SGStereoModel``;
* ``transformers.pipelines`` (``pipeline``): :mod:`sg_stereo.pipelines`, which registers the
  ``"stereo-matching"`` task.

Where such a module is already loaded when sg_stereo is imported, the registration runs at once.
"""

from __future__ import annotations

import importlib
import importlib.abc
import sys
from typing import Optional

#: transformers module -> the sg_stereo module whose import registers what it looks up
WATCHED = {
    "transformers.models.auto.configuration_auto": "sg_stereo.configuration_sg",
    "transformers.models.auto.modeling_auto": "sg_stereo.modeling_sg",
    "transformers.pipelines": "sg_stereo.pipelines",
}


class _RegisterAfterImport(importlib.abc.MetaPathFinder):
    """Finds nothing itself: for a watched module it takes the spec the other finders give and runs the
    registration right after the module has executed."""

    sg_stereo_hook = True  # marks every copy (a re-imported sg_stereo makes a new class): they skip each other

    def find_spec(self, fullname: str, path=None, target=None):
        if fullname not in WATCHED:
            return None
        spec = None
        for finder in sys.meta_path:
            if getattr(finder, "sg_stereo_hook", False) or not hasattr(finder, "find_spec"):
                continue
            spec = finder.find_spec(fullname, path, target)
            if spec is not None:
                break
        if spec is None or spec.loader is None or not hasattr(spec.loader, "exec_module"):
            return spec
        spec.loader = _RegisteringLoader(spec.loader, WATCHED[fullname])
        return spec


class _RegisteringLoader(importlib.abc.Loader):
    def __init__(self, loader: importlib.abc.Loader, then_import: str) -> None:
        self.loader, self.then_import = loader, then_import

    def create_module(self, spec) -> Optional[object]:
        return self.loader.create_module(spec)

    def exec_module(self, module) -> None:
        self.loader.exec_module(module)
        importlib.import_module(self.then_import)

    def __getattr__(self, name: str):  # get_source, is_package, ... of the real loader
        loader = self.__dict__.get("loader")
        if loader is None:  # a copy being built
            raise AttributeError(name)
        return getattr(loader, name)


def install() -> None:
    """Register now what is already loaded; watch for the rest (once per process)."""
    for watched, ours in WATCHED.items():
        if watched in sys.modules:
            importlib.import_module(ours)
    if not any(getattr(finder, "sg_stereo_hook", False) for finder in sys.meta_path):
        sys.meta_path.insert(0, _RegisterAfterImport())
