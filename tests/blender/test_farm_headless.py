"""`headless.py -- farm slurm JOB` inside Blender writes the same stage scripts as the shell's command
line, running Debian's python3 (not Blender's interpreter path), and they run."""
import json
import os
import subprocess


def test_farm_scripts_from_the_headless_entry_run_on_debians_python(tmp_path, addon):
    from toonsynth.blender import headless
    from toonsynth.demo import write_demo
    from toonsynth.demo.job import make_puppet, write_job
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


def test_a_bvh_job_exports_once_and_its_chunks_are_sized_from_the_bvh(tmp_path, addon, monkeypatch):
    from toonsynth.blender import headless
    from toonsynth import farm, job_motions
    from toonsynth.demo import write_demo
    from toonsynth.demo.job import make_puppet
    from toonsynth.job import load_job
    from toonsynth.skeleton_file import load_skeleton
    data = str(tmp_path / "data")
    manifest = write_demo(data, size=64, seed=3, frames=8, workers=1)
    make_puppet(data, str(tmp_path / "puppet"))
    path = str(tmp_path / "job.json")
    with open(path, "w") as f:
        json.dump({"source": {"bvh": "data/" + manifest["source"]["bvh"]},
                   "targets": [{"bvh": "data/" + t["bvh"], "name": t["name"]} for t in manifest["targets"]],
                   "exemplar": "data/exemplar/layers", "puppet": "puppet", "resolution": [64, 64],
                   "fps": manifest["fps"], "N": 3}, f)
    job = load_job(path)
    bound = {t["name"]: farm.target_length(job, t) for t in job["targets"]}   # from the BVH headers
    stages = farm.write_slurm_scripts(job, chunk=8)
    # BVH files are read by the core itself (no Blender): the farm needs no export stage for them.
    assert [s["name"] for s in stages][0] == "analyze" and not stages[0]["after"]
    assert headless.main(["export-motions", path]) == 0
    exact = {t["name"]: load_skeleton(job_motions.exported_path(job, "target " + t["name"])).joints.shape[0]
             for t in job["targets"]}
    for name in exact:            # an upper bound at most one frame over: a last chunk may find nothing
        assert exact[name] <= bound[name] <= exact[name] + 1, (name, exact[name], bound[name])
    assert job_motions.export_is_current(load_job(path))
    assert {t["name"]: farm.target_length(load_job(path), t) for t in job["targets"]} == exact

    def no_second_export(*a, **kw):
        raise AssertionError("exported again although the BVH files did not change")
    monkeypatch.setattr(headless, "export_motions", no_second_export)
    assert headless.main(["export-motions", path]) == 0
