"""`rgb2cad render`: CAD files to a content-addressed cache of view shards (headless Blender).

stage (the entry, render_cache) -> jobs (one object in a Blender worker process, packed into
a shard) with config (the depth grid), appearance (the randomised colour views) and exr
(reading Blender's output); builtin_objects are the demo's models; pix3d_pairs renders
Pix3D's training pairs. CAD files are loaded and checked by pipeline.meshes.
"""

from rgb2cad.pipeline.render.appearance import RGBDConfig
from rgb2cad.pipeline.render.config import RenderConfig
from rgb2cad.pipeline.render.stage import RenderOptions, RenderSummary, render_cache

__all__ = ["RGBDConfig", "RenderConfig", "RenderOptions", "RenderSummary", "render_cache"]
