"""Render farm: a job as Slurm batch jobs, one script per stage (docs/farm.md).

    export motions (BVH jobs only) -> analyze (once: the style-aware puppet and every target's motion
    stage, into the job's cache) -> render <target> (one array job per target, --chunk frames per
    task) -> finalize (every target's contact sheet and preview over its whole range)

Each stage waits for the one before to succeed (afterok). A failed chunk leaves finalize with a
dependency that can never be met: Slurm cancels it (--kill-on-invalid-dep, which the scripts are
submitted with, or DependencyParameters=kill_invalid_depend), and `wait` cancels it too, so nothing
stays pending; the other chunks finish, and resuming needs only the failed one. The scripts call this package's command line on the node; the
cache and outputs must be on a file system every node sees at the same path.
"""
import math
import os
import shlex
import shutil
import subprocess
import sys
import time

from . import frame_files
from .job import output_root

FAILED_STATES = {"FAILED", "CANCELLED", "TIMEOUT", "NODE_FAIL", "OUT_OF_MEMORY", "BOOT_FAIL", "DEADLINE",
                 "PREEMPTED", "REVOKED", "SPECIAL_EXIT"}


class FarmError(ValueError):
    """A job that cannot go to the farm, or a farm stage that failed: one line naming what."""


def launcher():
    """(command, environment) that run this package's command line on a farm node: Debian's python3
    (the interpreter the compiled module is built for) with the package's parent folder on the path
    (the checkout's python/, or the installed add-on whose `core` this package is)."""
    package = os.path.dirname(os.path.realpath(__file__))
    # Inside Blender (the headless entry), sys.executable is not the interpreter the module serves.
    inside_blender = "bpy" in sys.modules or not os.path.basename(sys.executable or "").startswith("python")
    exe = "/usr/bin/python3" if inside_blender else sys.executable
    return [exe, "-m", os.path.basename(package)], {"PYTHONPATH": os.path.dirname(package)}


def target_length(job, target):
    """A target's frame count (exact when its skeleton is on disk; for a BVH not exported yet, an upper
    bound from the file's header: chunks past the real end render nothing)."""
    from . import job_motions
    from .bvh_fk import read_bvh
    from .skeleton_file import load_skeleton
    role = "target " + target["name"]
    path = target["skeleton"] or (job_motions.exported_path(job, role) if job_motions.export_is_current(job) else None)
    try:
        if path:
            return int(load_skeleton(path).joints.shape[0])
        if target["bvh"]:
            bvh = read_bvh(target["bvh"])
            span = bvh.frame_count - 1
            if target["frames"]:
                fr = frame_files.parse_frame_range(target["frames"])
                span = fr[-1] - fr[0]
            return int(math.ceil(span * bvh.frame_time * job["fps"] - 1e-9)) + 1
    except (OSError, ValueError) as exc:
        raise FarmError("target '%s': %s" % (target["name"], str(exc).splitlines()[0])) from None
    raise FarmError("target '%s': an armature in a .blend; export the motions first (headless.py -- "
                    "export-motions JOB), then write the farm scripts" % target["name"])


def chunk_plan(job, chunk):
    """[(target name, [frame range text of each chunk])]: each target's range (the job's frame_range
    clamped to the target) cut into runs of `chunk` frames."""
    from .pipeline import target_frames
    if chunk < 1:
        raise FarmError("--chunk: must be at least 1, got %d" % chunk)
    plan = []
    for t in job["targets"]:
        whole = target_frames(job["frame_range"], target_length(job, t), t["name"], "frame_range")
        plan.append((t["name"], [frame_files._compact(whole[i:i + chunk]) for i in range(0, len(whole), chunk)]))
    return plan


def _safe(name):
    return "".join(c if c.isalnum() or c in "-_." else "_" for c in name)


def _script(path, stage, log, command, env, array=None, setup=""):
    lines = ["#!/bin/bash",
             "# ToonSynth render farm, stage '%s' (written by `toonsynth farm slurm`; docs/farm.md)" % stage,
             "#SBATCH --job-name=%s" % shlex.quote("toonsynth-" + _safe(stage.replace(" ", "-"))),
             "#SBATCH --output=%s" % log]
    if array is not None:
        lines.append("#SBATCH --array=0-%d" % (array - 1))
    lines += ["set -euo pipefail"] + ["export %s=%s" % (k, shlex.quote(v)) for k, v in sorted(env.items())]
    if setup:
        lines.append(setup)
    lines.append("exec " + command)
    tmp = frame_files.temporary_name(path)
    with open(tmp, "w") as f:
        f.write("\n".join(lines) + "\n")
    os.chmod(tmp, 0o755)
    os.replace(tmp, path)
    return path


def farm_folder(job):
    """Where the scripts and their logs go: slurm/ in the job's output folder."""
    return os.path.join(output_root(job["output"]["pattern"]), "slurm")


def write_slurm_scripts(job, chunk=10):
    """One sbatch script per stage in farm_folder(job). Returns [stage dict]: name, script, log
    (with %a for an array's task), chunks (frame ranges of an array's tasks, else None), after
    (names of the stages it waits for)."""
    from . import job_motions
    if not job["_path"]:
        raise FarmError("farm: the job must be a file (its path goes into the scripts)")
    plan = chunk_plan(job, chunk)
    folder = farm_folder(job)
    try:
        os.makedirs(folder, exist_ok=True)
    except OSError as exc:
        raise FarmError("output.pattern: cannot create the farm folder '%s' (%s)" % (folder, exc.strerror or exc)) from None
    cmd, env = launcher()
    run = " ".join(shlex.quote(c) for c in cmd)
    jobq = shlex.quote(job["_path"])
    stages = []

    def add(name, verb_args, after, chunks=None):
        base = os.path.join(folder, _safe(name.replace(" ", "-")))
        log = base + ("-%a.log" if chunks is not None else ".log")
        setup = ""
        command = "%s %s" % (run, verb_args)
        if chunks is not None:
            setup = "CHUNKS=(%s)" % " ".join(shlex.quote(c) for c in chunks)
            command += ' --frames "${CHUNKS[$SLURM_ARRAY_TASK_ID]}"'
        _script(base + ".sbatch", name, log, command, env, array=len(chunks) if chunks is not None else None,
                setup=setup)
        stages.append({"name": name, "script": base + ".sbatch", "log": log, "chunks": chunks, "after": after})

    first = []
    if job_motions.needs_blender(job):
        add("export", "export-motions %s --quiet" % jobq, [])
        first = ["export"]
    # --workers 0: every stage uses exactly the CPUs Slurm gave it (the frames do not depend on it).
    add("analyze", "analyze %s --motion-stage --workers 0 --quiet" % jobq, first)
    renders = []
    for name, chunks in plan:
        if not chunks:
            continue
        add("render " + name, "synthesize %s --target %s --workers 0 --quiet" % (jobq, shlex.quote(name)),
            ["analyze"], chunks)
        renders.append("render " + name)
    add("finalize", "finalize %s --quiet" % jobq, renders or ["analyze"])
    return stages


def _slurm(cmd, what):
    exe = shutil.which(cmd[0])
    if not exe:
        raise FarmError("%s: not found on PATH (install Debian's slurm-client, docs/farm.md)" % cmd[0])
    r = subprocess.run([exe] + cmd[1:], capture_output=True, text=True)
    if r.returncode != 0:
        msg = (r.stderr.strip() or r.stdout.strip() or "exit %d" % r.returncode).splitlines()[-1]
        raise FarmError("%s: %s" % (what, msg))
    return r.stdout


def submit(stages, sbatch_args=(), out=sys.stdout):
    """sbatch every stage with its afterok dependencies; sets stage['id'] and prints one line per stage.
    When a submission fails, the stages already queued are cancelled (nothing waits forever)."""
    ids = {}
    try:
        for st in stages:
            cmd = ["sbatch", "--parsable"]
            if st["after"]:
                cmd += ["--dependency=afterok:" + ":".join(ids[a] for a in st["after"]), "--kill-on-invalid-dep=yes"]
            cmd += list(sbatch_args) + [st["script"]]
            jid = _slurm(cmd, "sbatch %s" % st["script"]).strip().split(";")[0]
            if not jid.isdigit():
                raise FarmError("sbatch %s: unexpected answer %r" % (st["script"], jid))
            ids[st["name"]] = st["id"] = jid
            chunks = " (%d chunks)" % len(st["chunks"]) if st["chunks"] is not None else ""
            print("Submitted %s%s: job %s, log %s" % (st["name"], chunks, jid, st["log"]), file=out, flush=True)
    except BaseException:
        if ids:
            subprocess.run([shutil.which("scancel") or "scancel"] + list(ids.values()), capture_output=True)
        raise
    return stages


def job_states(ids):
    """{job or array task id ('12', '13_0'): (state, reason)} of the given jobs, as squeue lists them
    (finished jobs stay listed for the cluster's MinJobAge)."""
    # All of this user's jobs, filtered here: `--jobs` fails as a whole once one of them is purged.
    text = _slurm(["squeue", "--noheader", "--array", "--states=all", "--format=%i|%T|%r", "--me"], "squeue")
    wanted = set(ids)
    states = {}
    for line in text.splitlines():
        parts = line.strip().split("|")
        if len(parts) >= 2 and parts[0].split("_")[0] in wanted:
            states[parts[0]] = (parts[1], parts[2] if len(parts) > 2 else "")
    return states


def _accounting_states(stage):
    """{id: (state, '')} from Slurm's accounting (sacct) for a job squeue no longer lists; {} without it."""
    exe = shutil.which("sacct")
    if not exe:
        return {}
    r = subprocess.run([exe, "--noheader", "--parsable2", "--allocations", "--format=JobID,State", "--jobs=" + stage["id"]],
                       capture_output=True, text=True)
    out = {}
    for line in r.stdout.splitlines() if r.returncode == 0 else []:
        parts = line.split("|")
        if len(parts) == 2 and parts[0]:
            out[parts[0]] = (parts[1].split()[0] if parts[1] else "", "")
    return out


def _stage_entries(stage, states):
    jid = stage["id"]
    return {k: v for k, v in states.items() if k == jid or k.startswith(jid + "_")}


def wait(stages, poll=2.0, out=sys.stderr):
    """Wait until every stage completed (returns) or one failed: then cancel the stages that depend on
    it (they could never run) and raise FarmError naming the failed stage (and chunk) and its log."""
    done, unseen, errors = set(), {}, 0
    while True:
        try:
            states = job_states([st["id"] for st in stages])
            errors = 0
        except FarmError:
            errors += 1          # a busy controller: ask again, a few times
            if errors > 10:
                raise
            time.sleep(poll)
            continue
        failures, finished = [], True
        for order, st in enumerate(stages):
            entries = _stage_entries(st, states)
            if not entries and st["name"] not in done:
                entries = _accounting_states(st)
            if not entries:
                # Gone from squeue (the cluster's MinJobAge passed) and no accounting to ask.
                unseen[st["name"]] = unseen.get(st["name"], 0) + 1
                if unseen[st["name"]] > 30 and st["name"] not in done:
                    raise FarmError("farm stage '%s': job %s is no longer known to Slurm; see its log %s"
                                    % (st["name"], st["id"], st["log"]))
                finished = finished and st["name"] in done
                continue
            for key, (state, reason) in sorted(entries.items()):
                never = state == "PENDING" and "DependencyNeverSatisfied" in reason
                if state in FAILED_STATES or never:
                    failures.append((order, key, "never run: its dependency failed" if never else state, st))
            if st["chunks"] is None:
                complete = entries.get(st["id"], ("",))[0] == "COMPLETED"
            else:  # every task listed on its own (squeue --array) and completed
                complete = sum(1 for k, (state, _) in entries.items()
                               if k.split("_", 1)[-1].isdigit() and state == "COMPLETED") == len(st["chunks"])
            if complete:
                if st["name"] not in done:
                    done.add(st["name"])
                    print("farm: %s completed" % st["name"], file=out, flush=True)
            else:
                finished = False
        if failures:
            # The first failed stage is the cause; later ones were cancelled because of it.
            order, key, state, st = min(failures, key=lambda f: (f[0], "CANCELLED" in f[2], f[1]))
            # What waits on the failed stage can never run: cancel it. Its siblings (other chunks, other
            # targets) finish on their own, so that resuming only needs the failed chunk.
            doomed = {st["name"]}
            for s_ in stages:
                if set(s_["after"]) & doomed:
                    doomed.add(s_["name"])
            cancel = [s_["id"] for s_ in stages if s_["name"] in doomed - {st["name"]} and s_["name"] not in done]
            if cancel:
                subprocess.run([shutil.which("scancel") or "scancel"] + cancel, capture_output=True)
            where = "'%s'" % st["name"]
            log = st["log"]
            if st["chunks"] is not None and key.split("_", 1)[-1].isdigit() and "_" in key:
                task = int(key.split("_", 1)[1])
                where += " chunk %d (frames %s)" % (task, st["chunks"][task])
                log = log.replace("%a", str(task))
            raise FarmError("farm stage %s failed (%s, job %s); log: %s" % (where, state, key, log))
        if finished:
            return stages
        time.sleep(poll)


def slurm_main(args, out=sys.stdout):
    """`toonsynth farm slurm`: write the scripts; with --submit queue them, with --wait follow them."""
    from .job import load_job
    job = load_job(args.job)
    stages = write_slurm_scripts(job, chunk=args.chunk)
    for st in stages:
        print("Wrote %s" % st["script"], file=out, flush=True)
    if not (args.submit or args.wait):
        return 0
    try:
        extra = shlex.split(args.sbatch_args or "")
    except ValueError as exc:
        raise FarmError("--sbatch-args: %s" % exc) from None
    submit(stages, extra, out=out)
    if args.wait:
        wait(stages, poll=args.poll)
        print("farm: all stages completed; frames in %s" % output_root(job["output"]["pattern"]), file=out, flush=True)
    return 0
