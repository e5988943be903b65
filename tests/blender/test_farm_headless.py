"""`headless.py -- farm slurm JOB` inside Blender writes the same stage scripts as the shell's command
line, running Debian's python3 (not Blender's interpreter path), and they run."""
import json
import os
import subprocess


def test_farm_scripts_from_the_headless_entry_run_on_debians_python(tmp_path, addon):
    from toonsynth import headless
    from toonsynth.core.demo import write_demo
    from toonsynth.core.demo.job import make_puppet, write_job
    write_demo(str(tmp_path / "data"), size=64, seed=3, frames=8, workers=1)
    path = write_job(str(tmp_path), make_puppet(str(tmp_path / "data"), str(tmp_path / "puppet")), 64)
    with open(path) as f:
        job = json.load(f)
    job.update({"N": 3, "frame_range": "1-5"})
    with open(path, "w") as f:
        json.dump(job, f)
    assert headless.main(["farm", "slurm", path, "--chunk", "2"]) == 0
    folder = tmp_path / "out" / "slurm"
    assert sorted(os.listdir(folder)) == ["analyze.sbatch", "finalize.sbatch", "render-run.sbatch",
                                          "render-sneak.sbatch"]
    render = (folder / "render-run.sbatch").read_text()
    assert "exec /usr/bin/python3 -m toonsynth synthesize " in render and "CHUNKS=(1-2 3-4 5)" in render
    r = subprocess.run(["bash", str(folder / "analyze.sbatch")], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert os.path.isfile(tmp_path / "cache" / "style_puppet" / "analysis" / "fingerprint.txt")
    assert len(os.listdir(tmp_path / "cache" / "motion")) == 2        # both targets' motion stage
