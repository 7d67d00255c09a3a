"""The compiled kernels' cache in a read-only container.

numba compiles the pipeline's kernels (``service.pipeline.jaw_check`` and the others
marked ``@numba.njit(cache=True)``) on first use and keeps them in a cache directory,
which it only uses when it can write there: in ``__pycache__`` beside the sources on a
developer's machine, under ``NUMBA_CACHE_DIR`` (a tmpfs) in the images, whose root is
read-only. Compiling them takes 4-8 s of a replica's start on two cores, so the server
image compiles them once when it is built, into ``GRASPD_COMPILE_CACHE`` (read-only at
run time), and ``seed_compile_cache`` copies that into ``NUMBA_CACHE_DIR`` before the
warm-up plan: a replica then loads them in well under a second. An entry compiled for
another CPU than the one running is not used (numba keys entries by CPU) and is compiled
again, as without the copy.
"""

from __future__ import annotations

import argparse
import logging
import os
import shutil
import sys
from pathlib import Path

from service.core.params import PlanOptions
from service.core.transform import Transform
from service.pipeline.run import plan
from service.runtime.model_slots import default_selection, load_models
from service.scenes import synthetic

log = logging.getLogger("graspd")

SEED_VARIABLE = "GRASPD_COMPILE_CACHE"


def seed_compile_cache(environ: dict[str, str] | None = None) -> int:
    """Copy the files under ``$GRASPD_COMPILE_CACHE`` that ``$NUMBA_CACHE_DIR`` lacks into it;
    the number copied (0 when either is unset or the seed does not exist)."""
    environ = dict(os.environ) if environ is None else environ
    seed, target = environ.get(SEED_VARIABLE), environ.get("NUMBA_CACHE_DIR")
    if not seed or not target or not Path(seed).is_dir():
        return 0
    copied = 0
    for source in Path(seed).rglob("*"):
        destination = Path(target) / source.relative_to(seed)
        if source.is_file() and not destination.exists():
            destination.parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(source, destination)
            copied += 1
    log.info("compiled kernels copied from the image", extra={"files": copied, "to": target})
    return copied


def compile_kernels(models_dir: Path) -> None:
    """Plan the standard scene with the bundled models (every compiled kernel runs in it:
    the voxel grid, the outlier rule, the top-view hull, completion, the jaw check, the
    shape classifier's input), so that
    numba compiles them into its cache directory."""
    rendered = synthetic.render_point_cloud(synthetic.standard_scene(seed=0))
    models = load_models(default_selection(), models_dir)
    plan(rendered.points_world, PlanOptions(camera_pose=Transform.from_matrix(rendered.T_world_camera)), models=models)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m service.serving.compile_cache",
        description="Compile the pipeline's kernels into NUMBA_CACHE_DIR (the server image does, at build time).",
    )
    parser.add_argument("--models-dir", type=Path, required=True, help="the bundled models folder")
    args = parser.parse_args(argv)
    if not os.environ.get("NUMBA_CACHE_DIR"):
        parser.error("set NUMBA_CACHE_DIR to the directory the kernels go to")
    compile_kernels(args.models_dir)
    files = sum(1 for path in Path(os.environ["NUMBA_CACHE_DIR"]).rglob("*") if path.is_file())
    print(f"compiled kernels: {files} files in {os.environ['NUMBA_CACHE_DIR']}")
    return 0 if files else 1


if __name__ == "__main__":
    sys.exit(main())
