"""How many CPUs this process may use: what `workers: 0` means ("all cores").

os.cpu_count() is the machine's count; a farm task (Slurm's `--cpus-per-task`, taskset, a container
limit) may run on fewer, and starting more workers than that only makes them wait for each other.
"""
import os


def usable_cpus():
    """CPUs this process may run on: its affinity mask, capped by SLURM_CPUS_PER_TASK when set."""
    try:
        n = len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        n = os.cpu_count() or 1
    slurm = os.environ.get("SLURM_CPUS_PER_TASK", "").strip()
    if slurm.isdigit() and int(slurm) > 0:
        n = min(n, int(slurm))
    return max(1, n)


def worker_count(setting):
    """A job's `workers` setting (0 = every usable CPU) as a thread count."""
    return setting if setting and setting > 0 else usable_cpus()
