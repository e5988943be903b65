"""`toonsynth farm slurm` on a real one-node Slurm cluster brought up on 127.0.0.1 for this test
(munged, slurmctld, slurmd from Debian's packages; config, state and logs in a temporary folder; every
daemon stopped by its PID afterwards, also when a test fails). Skips only when the binaries are absent."""
import os
import pwd
import shutil
import socket
import subprocess
import time

import pytest

from farm_demo import cli, cli_cmd, cli_env, digests, make_demo, movie_frames, out_dir, variant

BINARIES = ("munged", "slurmctld", "slurmd", "sbatch", "squeue", "scancel", "sinfo")
MISSING = [b for b in BINARIES if shutil.which(b) is None]
pytestmark = pytest.mark.skipif(bool(MISSING), reason="Slurm binaries absent (%s): apt-get install slurmctld "
                                "slurmd slurm-client munge" % ", ".join(MISSING))


def _free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


SLURM_CONF = """ClusterName=toonsynth-test
SlurmctldHost={host}(127.0.0.1)
SlurmctldPort={ctld_port}
SlurmdPort={slurmd_port}
CommunicationParameters=NoCtldInAddrAny,NoInAddrAny
AuthType=auth/munge
CredType=cred/munge
AuthInfo=socket={d}/munge.socket
SlurmUser={user}
SlurmdUser={user}
StateSaveLocation={d}/state
SlurmdSpoolDir={d}/spool
SlurmctldPidFile={d}/slurmctld.pid
SlurmdPidFile={d}/slurmd.pid
SlurmctldLogFile={d}/slurmctld.log
SlurmdLogFile={d}/slurmd.log
PlugStackConfig={d}/plugstack.conf
ProctrackType=proctrack/linuxproc
TaskPlugin=task/affinity
DependencyParameters=kill_invalid_depend
SelectType=select/cons_tres
SelectTypeParameters=CR_CPU
SchedulerType=sched/builtin
SchedulerParameters=sched_interval=1
SlurmdParameters=config_overrides
AccountingStorageType=accounting_storage/none
JobAcctGatherType=jobacct_gather/none
JobCompType=jobcomp/none
MpiDefault=none
ReturnToService=2
KillWait=2
MinJobAge=600
NodeName=toonsynth-node NodeHostname={host} NodeAddr=127.0.0.1 CPUs={cpus} State=UNKNOWN
PartitionName=farm Nodes=toonsynth-node Default=YES MaxTime=INFINITE State=UP
"""


class Cluster:
    def __init__(self, folder):
        self.dir = folder
        self.procs = []
        self.env = cli_env(SLURM_CONF=os.path.join(folder, "slurm.conf"))

    def start(self):
        d = self.dir
        for sub in ("state", "spool"):
            os.makedirs(os.path.join(d, sub))
        open(os.path.join(d, "plugstack.conf"), "w").close()
        key = os.path.join(d, "munge.key")
        with open(key, "wb") as f:
            f.write(os.urandom(1024))
        os.chmod(key, 0o600)
        with open(os.path.join(d, "slurm.conf"), "w") as f:
            f.write(SLURM_CONF.format(host=socket.gethostname().split(".")[0], ctld_port=_free_port(),
                                      slurmd_port=_free_port(), d=d, user=pwd.getpwuid(os.getuid()).pw_name,
                                      cpus=len(os.sched_getaffinity(0))))
        conf = os.path.join(d, "slurm.conf")
        self._spawn("munged", ["munged", "-F", "-f", "--key-file=" + key, "--socket=%s/munge.socket" % d,
                               "--pid-file=%s/munged.pid" % d, "--log-file=%s/munged.log" % d,
                               "--seed-file=%s/munged.seed" % d])
        self._until(lambda: os.path.exists(os.path.join(d, "munge.socket")), "munged")
        self._spawn("slurmctld", ["slurmctld", "-D", "-f", conf])
        self._spawn("slurmd", ["slurmd", "-D", "-f", conf, "-N", "toonsynth-node"])
        self._until(lambda: self.slurm("sinfo", "--noheader", "--format=%T").stdout.strip() == "idle", "the node")

    def _spawn(self, name, cmd):
        log = open(os.path.join(self.dir, name + ".out"), "w")
        self.procs.append((name, subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, env=self.env)))

    def _until(self, ready, what, limit=60.0):
        end = time.monotonic() + limit
        while time.monotonic() < end:
            for name, p in self.procs:
                if p.poll() is not None:
                    raise RuntimeError("%s exited (%d): %s" % (name, p.returncode, self.logs()))
            if ready():
                return
            time.sleep(0.2)
        raise RuntimeError("%s did not come up in %g s: %s" % (what, limit, self.logs()))

    def logs(self):
        out = []
        for name in ("munged.out", "slurmctld.out", "slurmd.out", "slurmctld.log", "slurmd.log"):
            p = os.path.join(self.dir, name)
            if os.path.exists(p):
                out.append("%s: %s" % (name, " | ".join(open(p).read().splitlines()[-5:])))
        return "; ".join(out)

    def slurm(self, *cmd):
        return subprocess.run(list(cmd), capture_output=True, text=True, env=self.env)

    def queued(self):
        """Jobs neither finished nor cancelled."""
        r = self.slurm("squeue", "--noheader", "--array", "--format=%i|%T")
        return [ln for ln in r.stdout.splitlines() if ln.strip()]

    def states(self):
        r = self.slurm("squeue", "--noheader", "--array", "--states=all", "--format=%i|%j|%T")
        return [ln.split("|") for ln in r.stdout.splitlines() if ln.strip()]

    def stop(self):
        if self.procs:
            self.slurm("scancel", "--user=" + pwd.getpwuid(os.getuid()).pw_name)
            end = time.monotonic() + 20
            while self.queued() and time.monotonic() < end:
                time.sleep(0.3)
            # Each job step's slurmstepd keeps a socket in the spool folder until it has finished.
            spool = os.path.join(self.dir, "spool")
            while [n for n in os.listdir(spool) if n.startswith("toonsynth-node_")] and time.monotonic() < end:
                time.sleep(0.3)
        for name, p in reversed(self.procs):     # slurmd, slurmctld, then munged: each by its PID
            if p.poll() is None:
                p.terminate()
                try:
                    p.wait(timeout=15)
                except subprocess.TimeoutExpired:
                    p.kill()
                    p.wait()
        for pid in self._step_daemons():         # a step daemon slurmd left behind, by its PID
            try:
                os.kill(pid, 9)
            except ProcessLookupError:
                pass

    def _step_daemons(self):
        """PIDs of slurmstepd processes started by this cluster's slurmd (they carry its SLURM_CONF)."""
        mine = ("SLURM_CONF=" + self.env["SLURM_CONF"]).encode()
        pids = []
        for pid in filter(str.isdigit, os.listdir("/proc")):
            try:
                with open("/proc/%s/cmdline" % pid, "rb") as f:
                    if not f.read().startswith(b"slurmstepd"):
                        continue
                with open("/proc/%s/environ" % pid, "rb") as f:
                    if mine in f.read().split(b"\0"):
                        pids.append(int(pid))
            except OSError:
                continue
        return pids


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
    job = make_demo(str(tmp_path_factory.mktemp("farm_slurm")))
    r = cli("run", variant(job, "ref"), "--quiet")
    assert r.returncode == 0, r.stderr
    return job


def test_a_farm_run_gives_the_one_process_frames_and_whole_previews(cluster, demo):
    # Its own cache: the farm's analysis stage analyses for real, its chunks reuse it.
    job = variant(demo, "farm_ok", cache="farm_cache")
    r = subprocess.run(cli_cmd("farm", "slurm", job, "--chunk", "3", "--wait", "--poll", "0.5"),
                       capture_output=True, text=True, env=cluster.env, timeout=600)
    assert r.returncode == 0, r.stdout + r.stderr + cluster.logs()
    submitted = [ln.split(":")[0] for ln in r.stdout.splitlines() if ln.startswith("Submitted ")]
    assert submitted == ["Submitted analyze", "Submitted render sneak (3 chunks)", "Submitted render run (3 chunks)",
                         "Submitted finalize"]
    for target in ("sneak", "run"):
        folder, ref = out_dir(demo, "farm_ok", target), out_dir(demo, "ref", target)
        assert len(digests(ref)) == 8 and digests(folder) == digests(ref)       # every frame, byte for byte
        assert (digests(folder, False)["contact_sheet.png"] == digests(ref, False)["contact_sheet.png"])
        if shutil.which("ffprobe"):
            assert movie_frames(os.path.join(folder, "preview.mp4")) == 8         # the whole range, once
        for task, frames in enumerate(([1, 2, 3], [4, 5, 6], [7, 8])):           # chunk logs beside the scripts
            log = open(os.path.join(os.path.dirname(job), "farm_ok", "slurm", "render-%s-%d.log" % (target, task))).read()
            assert [ln for ln in log.splitlines() if ln.startswith("Saved: ")] == [
                "Saved: '%s'" % os.path.join(folder, "%04d.png" % f) for f in frames]
    assert cluster.queued() == []
    states = {name: state for _, name, state in cluster.states()}
    assert states["toonsynth-finalize"] == "COMPLETED"


def test_a_failed_chunk_fails_the_farm_run_and_cancels_finalize(cluster, demo):
    # Frame 5's guide file cannot be written (a folder holds its name): chunk 1 of 'run' (frames 4-6) fails.
    job = variant(demo, "farm_fail", cache="farm_cache", output={"guides": True})
    blocker = os.path.join(out_dir(demo, "farm_fail", "run"), "0005.seg.png")
    os.makedirs(blocker)
    before = {row[0] for row in cluster.states()}
    r = subprocess.run(cli_cmd("farm", "slurm", job, "--chunk", "3", "--wait", "--poll", "0.5"),
                       capture_output=True, text=True, env=cluster.env, timeout=300)
    assert r.returncode == 1, r.stdout + r.stderr
    log = os.path.join(os.path.dirname(job), "farm_fail", "slurm", "render-run-1.log")
    lines = [ln for ln in r.stderr.splitlines() if not ln.startswith("farm: ")]   # progress lines aside
    assert len(lines) == 1 and lines[0].startswith("toonsynth: error: farm stage 'render run' chunk 1 (frames 4-6) "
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
    assert sorted(s for n, s in new.values() if n == "toonsynth-render-run") == ["COMPLETED", "COMPLETED", "FAILED"]
    assert not os.path.exists(os.path.join(out_dir(demo, "farm_fail", "run"), "preview.mp4"))
    # Resuming: the failed chunk's command once the cause is fixed, then finalize (docs/farm.md).
    os.rmdir(blocker)
    assert cli("synthesize", job, "--target", "run", "--frames", "4-6", "--quiet").returncode == 0
    assert cli("finalize", job, "--quiet").returncode == 0
    frames = {k: v for k, v in digests(out_dir(demo, "farm_fail", "run")).items() if k[4:] == ".png"}
    assert frames == digests(out_dir(demo, "ref", "run"))
    if shutil.which("ffprobe"):
        assert movie_frames(os.path.join(out_dir(demo, "farm_fail", "run"), "preview.mp4")) == 8
