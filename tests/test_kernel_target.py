"""The CPU features the pipeline's compiled kernels are built for (``service.pipeline.kernel_target``)."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import llvmlite.binding as llvm
import pytest
from plan_fingerprint import plan_digest

from service.core.params import PlanOptions, ScoreParams
from service.core.transform import Transform
from service.pipeline.kernel_target import FULL_WIDTH, kernel_features
from service.pipeline.run import plan
from service.runtime.model_slots import default_selection, load_models
from service.scenes import synthetic

# The features a fresh process compiles (or loads from the cache) the jaw check with.
SCRIPT = """
import json
from service.pipeline import jaw_check
kernel = jaw_check._check_frames
features = kernel.targetctx.codegen().magic_tuple()[2]
print(json.dumps({"features": features}))
"""


# The standard scene's plan (every model, the analytic and default scorers), as digests.
PLAN_SCRIPT = """
import json
from test_kernel_target import standard_plan_digests
print(json.dumps(standard_plan_digests()))
"""


def standard_plan_digests() -> list[str]:
    models = load_models(default_selection())
    rendered = synthetic.render_point_cloud(synthetic.standard_scene(0))
    camera = Transform.from_matrix(rendered.T_world_camera)
    options = [PlanOptions(camera_pose=camera, score=ScoreParams(scorer="analytic")), PlanOptions(camera_pose=camera)]
    return [plan_digest(plan(rendered.points_world, o, models=models)) for o in options]


def run_script(script: str, env: dict[str, str], timeout_s: float = 120) -> dict | list:
    environ = {k: v for k, v in os.environ.items() if k not in ("NUMBA_CPU_FEATURES", "NUMBA_CPU_NAME")}
    environ["PYTHONPATH"] = os.pathsep.join([os.path.dirname(__file__), environ.get("PYTHONPATH", "")])
    result = subprocess.run(
        [sys.executable, "-c", script], env={**environ, **env}, capture_output=True, text=True, timeout=timeout_s
    )
    assert result.returncode == 0, result.stderr
    return json.loads(result.stdout)


def compiled_features(env: dict[str, str]) -> str:
    result = run_script(SCRIPT, env)
    assert isinstance(result, dict)
    return str(result["features"])


def test_only_an_avx512_host_loses_the_256_bit_preference() -> None:
    assert kernel_features("+avx2,+avx512f,+fma") == f"+avx2,+avx512f,+fma,{FULL_WIDTH}"
    assert kernel_features("+avx2,-avx512f,+fma") == "+avx2,-avx512f,+fma"  # e.g. Zen 3: nothing wider to use
    assert kernel_features("+neon,+fp-armv8") == "+neon,+fp-armv8"


def test_the_kernels_compile_for_this_host_at_full_width() -> None:
    host = llvm.get_host_cpu_features().flatten()
    assert compiled_features({}) == kernel_features(host)


def test_numbas_own_variables_win() -> None:
    # A feature string that is neither the host's nor ours, on any CPU (nothing is compiled
    # here: the process only reads what its codegen was set up with).
    asked = llvm.get_host_cpu_features().flatten() + ",+prefer-256-bit"
    assert compiled_features({"NUMBA_CPU_FEATURES": asked}) == asked


@pytest.mark.skipif(
    "+avx512f" not in llvm.get_host_cpu_features().flatten().split(","),
    reason="without AVX-512 the kernels get the host's own features: nothing to compare",
)
def test_full_width_kernels_plan_what_the_host_tuning_plans() -> None:
    # The fastmath kernels' reductions could regroup with the vector width; the plans must not move.
    # The other process compiles the kernels for the host's own features (its own cache entries).
    host = llvm.get_host_cpu_features().flatten()
    assert run_script(PLAN_SCRIPT, {"NUMBA_CPU_FEATURES": host}, timeout_s=600) == standard_plan_digests()
