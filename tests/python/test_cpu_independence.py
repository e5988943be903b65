"""Results do not depend on the SIMD kernels the libraries pick by CPU.

A second machine cannot be had in a test, but the libraries can be made to pick other kernels on this
one: OPENCV_CPU_DISABLE takes OpenCV down to its SSE2 kernels, NPY_DISABLE_CPU_FEATURES numpy to its
baseline ones. Each run is a fresh interpreter (the variables are read when the libraries load); every
one must give the same bytes as the plain run. OpenBLAS's kernel set does change the bytes (OpenCV's
LAPACK calls go through it), which is why toonsynth pins it (OPENBLAS_CORETYPE, toonsynth/cpu_pins.py).
The case is the analysis (layered registration with its ECC affine start, residual, rectified
textures) of a synthetic puppet frame and a guided synthesis: the stages that call OpenCV's float
kernels (dot, ECC, blur, resize, warps), fed by numpy-generated ground truth.
"""
import os
import subprocess
import sys

import pytest

from conftest import ROOT

CASE = r"""
import hashlib, sys, tempfile
import toonsynth
import numpy as np
from toonsynth import _native, analysis, puppet_create as pc, puppet_file as pf
from testdata import synthetic_puppet as sp
if "--opencv-dispatch" in sys.argv:  # the mutant: OpenCV's run-time dispatch back on
    import cv2
    cv2.setUseOptimized(True)
digest = hashlib.sha256()
layers, joints = sp.make_synthetic_layers(256, 0)
puppet = pc.create_puppet(list(layers.items()), joints, sp.layer_follows())
with tempfile.TemporaryDirectory() as d:
    pf.save_puppet(d, puppet)
    an = analysis.Analyzer(d)
attach = {l["name"]: {puppet["joint_names"].index(j): p for j, p in l["attachments"].items()} for l in puppet["layers"]}
frame = sp.deform_frame(layers, sp.synthetic_bones(joints), attach, seed=2)
for n in an.layer_names:
    digest.update(frame["frame_layers"][n].tobytes())
r = an.analyze_frame([frame["frame_layers"][n] for n in an.layer_names], [None] * len(an.layer_names), frame["source_joints"])
for key in ("deformed", "maps", "textures"):
    for a in r[key]:
        digest.update(np.ascontiguousarray(a).tobytes())
rng = np.random.default_rng(5)
style = rng.integers(0, 256, (48, 56, 3), dtype=np.uint8)
guide = np.dstack(np.meshgrid(np.linspace(0, 255, 56), np.linspace(0, 255, 48)) + [np.full((48, 56), 128.0)]).astype(np.uint8)
out, nnf = _native.synthesize(style, [guide], [np.ascontiguousarray(guide[::-1])])
digest.update(out.tobytes())
digest.update(nnf.tobytes())
print(digest.hexdigest())
"""

# What each run asks the libraries for instead of what this CPU would get.
KERNEL_CHOICES = {
    "plain": {},
    "OpenCV SSE2 kernels": {"OPENCV_CPU_DISABLE": "SSE3,SSSE3,SSE4_1,SSE4_2,POPCNT,FP16,AVX,AVX2,FMA3,AVX512_SKX"},
    "numpy without AVX2": {"NPY_DISABLE_CPU_FEATURES": "AVX2 FMA3"},
}


def _digest(extra_env, *args):
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([os.path.join(ROOT, "python"), os.path.join(ROOT, "tests")]),
               OMP_NUM_THREADS="2", **extra_env)
    r = subprocess.run([sys.executable, "-c", CASE, *args], env=env, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    return r.stdout.strip()


def test_pins_ask_for_the_avx2_kernels_and_leave_the_users_settings():
    from toonsynth import cpu_pins
    env = {}
    assert cpu_pins.pin(env, {"avx2", "fma", "avx512f"}) == env
    assert env == {"OPENBLAS_CORETYPE": "Haswell", "NPY_DISABLE_CPU_FEATURES": cpu_pins.NUMPY_AVX512}
    env = {}
    cpu_pins.pin(env, {"avx2", "fma"})  # numpy warns when asked to disable features the CPU lacks
    assert env == {"OPENBLAS_CORETYPE": "Haswell"}
    env = {"OPENBLAS_CORETYPE": "SkylakeX"}
    assert cpu_pins.pin(env, {"avx2", "fma"}) == {} and env == {"OPENBLAS_CORETYPE": "SkylakeX"}
    assert cpu_pins.pin({}, {"sse2"}) == {}  # no AVX2: OpenBLAS's Haswell kernels would not run


def test_a_toonsynth_process_runs_openblas_pinned():
    """OpenBLAS's kernel set changes the analysis bytes here, so every toonsynth process must get the pin."""
    env = {k: v for k, v in os.environ.items() if k != "OPENBLAS_CORETYPE"}
    env["PYTHONPATH"] = os.path.join(ROOT, "python")
    r = subprocess.run([sys.executable, "-c", "import os, toonsynth; print(os.environ.get('OPENBLAS_CORETYPE'))"],
                       env=env, capture_output=True, text=True, check=True)
    assert r.stdout.strip() == ("Haswell" if _has("avx2") and _has("fma") else "None")


def _has(flag):
    with open("/proc/cpuinfo") as f:
        return any(line.startswith("flags") and flag in line.split() for line in f)


@pytest.mark.skipif(not (_has("avx2") and _has("fma")), reason="the project's machines have AVX2 + FMA")
def test_analysis_and_synthesis_give_the_same_bytes_whatever_kernels_the_libraries_pick():
    digests = {name: _digest(env) for name, env in KERNEL_CHOICES.items()}
    assert len(set(digests.values())) == 1, digests


@pytest.mark.skipif(not (_has("avx2") and _has("fma")), reason="the project's machines have AVX2 + FMA")
def test_the_check_above_sees_opencvs_dispatch():
    """The oracle's own check: with OpenCV's run-time dispatch on (what the pin turns off), its AVX2 and SSE2
    kernels do give different bytes on this case, so the test above would catch a lost pin."""
    sse2 = KERNEL_CHOICES["OpenCV SSE2 kernels"]
    assert _digest({}, "--opencv-dispatch") != _digest(sse2, "--opencv-dispatch")


def _build_arch():
    from conftest import BUILD
    with open(os.path.join(BUILD, "CMakeCache.txt")) as f:
        for line in f:
            if line.startswith("TOONSYNTH_ARCH:"):
                return line.strip().split("=", 1)[1]
    return None


# Registers each baseline must not use: x86-64-v2 has no AVX (ymm), neither baseline has AVX-512 (zmm, k masks).
FORBIDDEN = {"x86-64-v2": ("%ymm", "%zmm", "{%k"), "x86-64-v3": ("%zmm", "{%k")}


def test_the_portable_build_uses_no_instruction_beyond_its_baseline():
    """The module and the synthesis program of a portable build (TOONSYNTH_ARCH x86-64-v2/v3) run alike on
    every CPU of the class: no AVX-512 (and for v2 no AVX) instruction in their machine code."""
    from conftest import BUILD
    import glob
    arch = _build_arch()
    if arch not in FORBIDDEN:
        pytest.skip("build under test is TOONSYNTH_ARCH=%s (tuned for its CPU, not portable by design)" % arch)
    binaries = glob.glob(os.path.join(BUILD, "python", "toonsynth", "_native*.so")) + [os.path.join(BUILD, "bin", "toonsynth-synth")]
    for path in binaries:
        asm = subprocess.run(["objdump", "-d", "--no-show-raw-insn", path], capture_output=True, text=True, check=True).stdout
        assert len(asm) > 10000, path
        bad = [line for line in asm.splitlines() if any(r in line for r in FORBIDDEN[arch])]
        assert not bad, "%s (%s) uses %d instructions beyond its baseline, e.g. %s" % (path, arch, len(bad), bad[:3])
