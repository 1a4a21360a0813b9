"""Procedural stereo scenes written in the SceneFlow (FlyingThings3D) layout.

Each scene is a slanted, textured background plane plus many textured, slanted planar shapes
(ellipses, star polygons, smooth blobs) at random depths, seen by a rectified stereo pair, rendered
with exact sub-pixel ground truth, an exact occlusion mask and optional per-view photometric effects.

The modules, by job (each imports only those listed before it):

- :mod:`~sg_stereo.data.synthetic.textures`: procedural textures and crops of natural photographs
  (``textures=``, :data:`NATURAL_TEXTURE_FILES`).
- :mod:`~sg_stereo.data.synthetic.scenes`: planar shapes and surfaces, the scene layouts of each
  ``generator_version``.
- :mod:`~sg_stereo.data.synthetic.render`: both views by sampling, the occlusion mask, photometric
  camera effects; :func:`render_pair` and :class:`SyntheticPair`.
- :mod:`~sg_stereo.data.synthetic.writer`: :func:`generate_synthetic_sceneflow`, a SceneFlow-layout
  dataset on disk (worker processes, ``synthetic_sceneflow.json``).

The loaded-photograph cache is ``textures._PHOTOS`` (patch it there, not here).
"""

from __future__ import annotations

from .render import SyntheticPair, render_pair
from .scenes import GENERATOR_VERSION
from .textures import NATURAL_TEXTURE_FILES, TEXTURE_MODES, natural_texture_paths
from .writer import generate_synthetic_sceneflow

# Importable from here as before the split, though not in __all__: the command line
# (sg_stereo.commands.make_synthetic) and the tests use these.
from .render import _render_surfaces  # noqa: F401, E402
from .scenes import GENERATOR_VERSIONS, _fronto_surface  # noqa: F401, E402
from .textures import NATURAL_SHARE, _photos  # noqa: F401, E402
from .writer import default_workers  # noqa: F401, E402

__all__ = ["GENERATOR_VERSION", "NATURAL_TEXTURE_FILES", "TEXTURE_MODES", "SyntheticPair", "render_pair",
           "generate_synthetic_sceneflow", "natural_texture_paths"]
