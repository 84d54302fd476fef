"""The Blender worker: a separate process with its own small protocol (worker.protocol).

`rgb2cad.worker.blender` runs inside that process and is the one module that imports bpy;
the render stage (pipeline.render.jobs) starts it and speaks to it through files and a pipe.
"""
