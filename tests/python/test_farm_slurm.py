"""`toonsynth farm slurm` on a real one-node Slurm cluster brought up on 127.0.0.1 for this test
(munged, slurmctld, slurmd from Debian's packages; config, state and logs in a temporary folder; every
daemon stopped by its PID afterwards, also when a test fails). Skips only when the binaries are absent."""
import os
import shutil
import subprocess
import time

import pytest

from demo_jobs import cli, cli_cmd, digests, movie_frames, out_dir, reference_demo, variant
from slurm_cluster import Cluster

BINARIES = ("munged", "slurmctld", "slurmd", "sbatch", "squeue", "scancel", "sinfo")
MISSING = [b for b in BINARIES if shutil.which(b) is None]
pytestmark = pytest.mark.skipif(bool(MISSING), reason="Slurm binaries absent (%s): apt-get install slurmctld "
                                "slurmd slurm-client munge" % ", ".join(MISSING))


@pytest.fixture(scope="module")
def cluster(tmp_path_factory):
    c = Cluster(str(tmp_path_factory.mktemp("slurm")))
    try:
        c.start()
        yield c
    finally:
        c.stop()


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    return reference_demo(str(tmp_path_factory.mktemp("farm_slurm")))


def test_a_farm_run_gives_the_one_process_frames_and_whole_previews(cluster, demo):
    # Its own cache: the farm's analysis stage analyses for real, its chunks reuse it.
    job = variant(demo, "farm_ok", cache="farm_cache")
    r = subprocess.run(cli_cmd("farm", "slurm", job, "--chunk", "4", "--wait", "--poll", "0.5"),
                       capture_output=True, text=True, env=cluster.env, timeout=600)
    assert r.returncode == 0, r.stdout + r.stderr + cluster.logs()
    submitted = [ln.split(":")[0] for ln in r.stdout.splitlines() if ln.startswith("Submitted ")]
    assert submitted == ["Submitted analyze", "Submitted render sneak (2 chunks)", "Submitted render run (2 chunks)",
                         "Submitted finalize"]
    for target in ("sneak", "run"):
        folder, ref = out_dir(demo, "farm_ok", target), out_dir(demo, "ref", target)
        assert len(digests(ref)) == 8 and digests(folder) == digests(ref)       # every frame, byte for byte
        assert (digests(folder, False)["contact_sheet.png"] == digests(ref, False)["contact_sheet.png"])
        if shutil.which("ffprobe"):
            assert movie_frames(os.path.join(folder, "preview.mp4")) == 8         # the whole range, once
        for task, frames in enumerate(([1, 2, 3, 4], [5, 6, 7, 8])):             # chunk logs beside the scripts
            log = open(os.path.join(os.path.dirname(job), "farm_ok", "slurm", "render-%s-%d.log" % (target, task))).read()
            assert [ln for ln in log.splitlines() if ln.startswith("Saved: ")] == [
                "Saved: '%s'" % os.path.join(folder, "%04d.png" % f) for f in frames]
    assert cluster.queued() == []
    states = {name: state for _, name, state in cluster.states()}
    assert states["toonsynth-finalize"] == "COMPLETED"


def test_a_failed_chunk_fails_the_farm_run_and_cancels_finalize(cluster, demo):
    # Frame 5's guide file cannot be written (a folder holds its name): chunk 1 of 'run' (frames 5-8) fails.
    job = variant(demo, "farm_fail", cache="farm_cache", output={"guides": True})
    blocker = os.path.join(out_dir(demo, "farm_fail", "run"), "0005.seg.png")
    os.makedirs(blocker)
    before = {row[0] for row in cluster.states()}
    r = subprocess.run(cli_cmd("farm", "slurm", job, "--chunk", "4", "--wait", "--poll", "0.5"),
                       capture_output=True, text=True, env=cluster.env, timeout=300)
    assert r.returncode == 1, r.stdout + r.stderr
    log = os.path.join(os.path.dirname(job), "farm_fail", "slurm", "render-run-1.log")
    lines = [ln for ln in r.stderr.splitlines() if not ln.startswith("farm: ")]   # progress lines aside
    assert len(lines) == 1 and lines[0].startswith("toonsynth: error: farm stage 'render run' chunk 1 (frames 5-8) "
                                                   "failed (FAILED, job ")
    assert lines[0].endswith("; log: %s" % log)
    assert "toonsynth: error:" in open(log).read() and "0005.seg.png" in open(log).read()
    # Finalize (after the failed chunk) was cancelled at once; the other chunks finish on their own and
    # nothing of this submission is left pending.
    end = time.monotonic() + 300
    while cluster.queued() and time.monotonic() < end:
        time.sleep(0.5)
    assert cluster.queued() == []
    new = {row[0]: (row[1], row[2]) for row in cluster.states() if row[0] not in before}
    assert sorted(s for n, s in new.values() if n == "toonsynth-finalize") == ["CANCELLED"]
    assert sorted(s for n, s in new.values() if n == "toonsynth-render-run") == ["COMPLETED", "FAILED"]
    assert not os.path.exists(os.path.join(out_dir(demo, "farm_fail", "run"), "preview.mp4"))
    # Resuming: the failed chunk's command once the cause is fixed, then finalize (docs/farm.md).
    os.rmdir(blocker)
    assert cli("synthesize", job, "--target", "run", "--frames", "5-8", "--quiet").returncode == 0
    assert cli("finalize", job, "--quiet").returncode == 0
    frames = {k: v for k, v in digests(out_dir(demo, "farm_fail", "run")).items() if k[4:] == ".png"}
    assert frames == digests(out_dir(demo, "ref", "run"))
    if shutil.which("ffprobe"):
        assert movie_frames(os.path.join(out_dir(demo, "farm_fail", "run"), "preview.mp4")) == 8
