"""What the render stage and the Blender worker process agree on.

The parent writes JOB_DIR/job.json and JOB_DIR/mesh.npz, starts
`python -m rgb2cad.worker.blender JOB_DIR`, and reads one `RGB2CAD_VIEW i` line on the
worker's stdout per rendered view; the worker writes one multilayer EXR per view into
JOB_DIR/exr and JOB_DIR/result.json last.
"""

WORKER_MODULE = "rgb2cad.worker.blender"
PROGRESS_PREFIX = "RGB2CAD_VIEW"
