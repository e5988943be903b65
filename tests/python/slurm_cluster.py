"""A one-node Slurm cluster on 127.0.0.1 for tests and benchmarks: munged, slurmctld and slurmd from
Debian's packages, config, state and logs in one folder, every daemon stopped by its PID."""
import os
import pwd
import socket
import subprocess
import time

from demo_jobs import cli_env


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

    def daemon_cpu_seconds(self):
        """CPU seconds (user + system) the daemons have used so far."""
        total = 0.0
        for _, p in self.procs:
            try:
                with open("/proc/%d/stat" % p.pid) as f:
                    fields = f.read().rsplit(")", 1)[1].split()
                total += (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
            except OSError:
                pass
        return total
