"""Image build helper: the serving venv without what the server never imports.

``python docker/serving_deps.py requirements [EXTRA]`` prints pyproject.toml's
dependencies (or an extra's) one a line, open3d left out; ``open3d`` prints the
open3d requirement alone. open3d-cpu declares dash, plotly, flask, ipywidgets,
nbformat and configargparse for its notebook and browser visualisers (about
110 MB with what they pull in); the server uses none of them, so the image
installs open3d with ``--no-deps`` and the rest from this list.

``python docker/serving_deps.py trim-open3d`` then makes ``import open3d`` work
without them and removes what only a GUI or the ML bindings load: open3d's
``visualization`` package imports ``draw_plotly`` (plotly + dash) at import time,
which becomes optional; the TensorFlow / PyTorch op libraries, the GUI resources
and the bundled examples go. It fails loudly if open3d's layout is not the one
it was written for, so a new open3d release cannot silently break the image.
"""

from __future__ import annotations

import importlib.util
import shutil
import sys
import tomllib
from pathlib import Path

PYPROJECT = Path("pyproject.toml")
PLOTLY_IMPORTS = (
    "from .draw_plotly import get_plotly_fig\n",
    "from .draw_plotly import draw_plotly\n",
    "from .draw_plotly import draw_plotly_server\n",
)
OPTIONAL_PLOTLY = (
    "try:  # plotly and dash are left out of the graspd image (docker/serving_deps.py)\n"
    "    from .draw_plotly import draw_plotly, draw_plotly_server, get_plotly_fig\n"
    "except ImportError:\n"
    "    pass\n"
)
# Loaded only by open3d.ml.tf / open3d.ml.torch, the GUI renderer and nobody, respectively.
UNUSED = ("open3d_tf_ops.so", "open3d_torch_ops.so", "resources", "examples", "labextension", "nbextension")


def requirements(extra: str | None) -> list[str]:
    project = tomllib.loads(PYPROJECT.read_text())["project"]
    deps = project["dependencies"] if extra is None else project["optional-dependencies"][extra]
    return [d for d in deps if not d.startswith("open3d")]


def open3d_requirement() -> str:
    deps = tomllib.loads(PYPROJECT.read_text())["project"]["dependencies"]
    (spec,) = (d for d in deps if d.startswith("open3d"))
    return spec


def trim_open3d() -> None:
    spec = importlib.util.find_spec("open3d")  # finds the package without importing it
    if spec is None or spec.origin is None:
        raise SystemExit("trim-open3d: open3d is not installed")
    package = Path(spec.origin).parent
    init = package / "visualization" / "__init__.py"
    text = init.read_text()
    missing = [line for line in PLOTLY_IMPORTS if line not in text]
    if missing:
        raise SystemExit(f"trim-open3d: {init} does not import draw_plotly as expected: {missing}")
    for line in PLOTLY_IMPORTS[1:]:
        text = text.replace(line, "")
    init.write_text(text.replace(PLOTLY_IMPORTS[0], OPTIONAL_PLOTLY))
    for name in UNUSED:
        path = package / name
        if not path.exists():
            raise SystemExit(f"trim-open3d: {path} not found")
        shutil.rmtree(path) if path.is_dir() else path.unlink()


def main(argv: list[str]) -> int:
    if argv[:1] == ["requirements"] and len(argv) <= 2:
        print("\n".join(requirements(argv[1] if len(argv) == 2 else None)))
    elif argv == ["open3d"]:
        print(open3d_requirement())
    elif argv == ["trim-open3d"]:
        trim_open3d()
    else:
        print("usage: serving_deps.py requirements [EXTRA] | open3d | trim-open3d", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
