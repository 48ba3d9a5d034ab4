"""One process renders with EGL (Mesa llvmpipe) and trains with torch, in either order (sg_bench/_llvm_guard.py).

Each case runs in a fresh interpreter: the crash being guarded against is a SIGSEGV when triton's library is
first opened after Mesa's, which no in-process test could survive or undo.
"""

import os
import subprocess
import sys
import textwrap

import pytest

pytest.importorskip("torch")

RENDER = """
import gymnasium as gym
import sg_bench
env = gym.make("sg_bench/PineappleBowl-v0", image_size=32)
obs, _ = env.reset(seed=0)
assert obs["wrist_rgb"].std() > 0, "the render came back blank"
"""

TRAIN = """
import torch
param = torch.nn.Parameter(torch.zeros(4))
optimiser = torch.optim.Adam([param], lr=0.1)
for _ in range(3):
    optimiser.zero_grad()
    loss = ((param - 1.0) ** 2).sum()
    loss.backward()
    optimiser.step()
assert float(param.detach().min()) > 0.2, param
"""

RAW_MUJOCO_RENDER = """
import mujoco
model = mujoco.MjModel.from_xml_string("<mujoco><worldbody><light pos='0 0 2'/><geom size='.1'/></worldbody></mujoco>")
data = mujoco.MjData(model)
mujoco.mj_forward(model, data)
renderer = mujoco.Renderer(model, 32, 32)
renderer.update_scene(data)
assert renderer.render().std() > 0
"""


def _run(*parts: str) -> subprocess.CompletedProcess:
    code = "\n".join(textwrap.dedent(p) for p in parts) + "\nprint('DONE')\n"
    env = dict(os.environ, MUJOCO_GL="egl", OMP_NUM_THREADS="1")
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=300)


@pytest.mark.parametrize(
    "order",
    [
        pytest.param((RENDER, TRAIN), id="render-then-train"),
        pytest.param((TRAIN, RENDER), id="train-then-render"),
        pytest.param((RAW_MUJOCO_RENDER, RENDER, TRAIN), id="gl-context-before-sg_bench-import"),
    ],
)
def test_a_process_renders_and_trains_in_either_order(order):
    proc = _run(*order)
    assert proc.returncode == 0, f"exit {proc.returncode} (-11 is SIGSEGV)\n{proc.stdout}\n{proc.stderr[-3000:]}"
    assert proc.stdout.strip().endswith("DONE")


def test_guard_opens_triton_before_any_gl_context():
    from sg_bench import _llvm_guard

    proc = _run("import sg_bench\nfrom sg_bench import _llvm_guard\nprint(_llvm_guard.guard())")
    assert proc.returncode == 0, proc.stderr
    if _llvm_guard.triton_library() is None:
        assert "triton not installed" in proc.stdout or "already guarded" in proc.stdout
    else:  # the first call, at import, opened it; a second call reports that
        assert "already guarded" in proc.stdout
