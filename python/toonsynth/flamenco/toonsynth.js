// ToonSynth job type for Flamenco 3 (a job compiler script; docs/farm.md).
// Install: copy this file into the `scripts` folder next to the flamenco-manager executable.
//
// The same stages as `toonsynth farm slurm`: export motions (BVH jobs only) -> analyze (once: the
// style-aware puppet and every target's motion stage, into the job's cache) -> render each target in
// chunks of `chunk_size` frames -> finalize (contact sheets and previews over the whole range). Each
// task waits for the one(s) before it. Every task runs the `toonsynth` command line, which prints one
// `Saved: '<path>'` line per frame. The job file, its cache and its outputs must be on storage every
// Worker sees at the same path.

const TOONSYNTH_TASK_TYPE = "misc";  // ToonSynth tasks run no Blender; the export does.

const JOB_TYPE = {
    label: "ToonSynth",
    description: "Synthesize hand-colored animation from a ToonSynth job file",
    settings: [
        { key: "job_file", type: "string", subtype: "file_path", required: true,
          description: "The ToonSynth job file (JSON), on shared storage" },
        { key: "targets", type: "string", required: true,
          description: "Target names of the job to render, comma separated (e.g. 'sneak, run')" },
        { key: "frames", type: "string", required: true,
          description: "Frames to render of each target, e.g. '1-48'; a shorter target renders up to its end" },
        { key: "chunk_size", type: "int32", default: 10,
          description: "Number of frames one render task renders" },
        { key: "export_motions", type: "bool", default: false,
          description: "The job's motions are BVH files: export them once (with Blender) before analysing" },
        { key: "toonsynth", type: "string", default: "toonsynth",
          description: "The toonsynth command on the Workers (scripts/setup links it into /usr/local/bin)" },
    ]
};

function compileJob(job) {
    const settings = job.settings;
    const jobFile = settings.job_file;
    const targets = String(settings.targets).split(",").map((t) => t.trim()).filter((t) => t.length > 0);
    if (!jobFile) throw new Error("job_file: the ToonSynth job file is required");
    if (targets.length === 0) throw new Error("targets: name at least one target of the job");
    const chunkSize = Number(settings.chunk_size);
    if (!Number.isInteger(chunkSize) || chunkSize < 1) throw new Error("chunk_size: must be an integer >= 1, got " + settings.chunk_size);
    const chunks = chunkFrames(parseFrames(String(settings.frames)), chunkSize);
    const exe = settings.toonsynth || "toonsynth";

    let before = [];
    if (settings.export_motions) {
        const exportTask = author.Task("export-motions", "blender");
        exportTask.addCommand(toonsynthCommand(exe, ["export-motions", jobFile, "--quiet"]));
        job.addTask(exportTask);
        before = [exportTask];
    }
    const analyzeTask = author.Task("analyze", TOONSYNTH_TASK_TYPE);
    // --workers 0: the task uses every CPU it may run on (the frames do not depend on it).
    analyzeTask.addCommand(toonsynthCommand(exe, ["analyze", jobFile, "--motion-stage", "--workers", "0", "--quiet"]));
    addDependencies(analyzeTask, before);
    job.addTask(analyzeTask);

    const renderTasks = [];
    for (const target of targets) {
        for (const frames of chunks) {
            const task = author.Task("render-" + target + "-" + frames, TOONSYNTH_TASK_TYPE);
            task.addCommand(toonsynthCommand(exe, ["synthesize", jobFile, "--target", target, "--frames", frames,
                                                   "--workers", "0", "--quiet"]));
            task.addDependency(analyzeTask);
            job.addTask(task);
            renderTasks.push(task);
        }
    }
    const finalizeTask = author.Task("finalize", TOONSYNTH_TASK_TYPE);
    const finalizeArgs = ["finalize", jobFile, "--quiet"];
    for (const target of targets) finalizeArgs.push("--target", target);
    finalizeTask.addCommand(toonsynthCommand(exe, finalizeArgs));
    addDependencies(finalizeTask, renderTasks);
    job.addTask(finalizeTask);
}

function toonsynthCommand(exe, args) {
    return author.Command("exec", { exe: exe, args: args });
}

function addDependencies(task, others) {
    for (const other of others) task.addDependency(other);
}

// "1-10, 12, 20-25" -> sorted unique frame numbers (the toonsynth command line's syntax).
function parseFrames(text) {
    const frames = new Set();
    for (const raw of text.split(",")) {
        const part = raw.trim();
        const m = /^(\d+)(?:\s*-\s*(\d+))?$/.exec(part);
        if (!m) throw new Error("frames: bad item '" + part + "' in '" + text + "' (use e.g. 1-48,60)");
        const a = parseInt(m[1], 10), b = m[2] === undefined ? a : parseInt(m[2], 10);
        if (b < a) throw new Error("frames: '" + part + "' runs backwards");
        if (a < 1) throw new Error("frames: frame numbers start at 1, got '" + part + "'");
        for (let f = a; f <= b; f++) frames.add(f);
    }
    return Array.from(frames).sort((x, y) => x - y);
}

// Consecutive runs of at most chunkSize frames, each as a range text ("1-10", "11-12,15").
function chunkFrames(frames, chunkSize) {
    const chunks = [];
    for (let i = 0; i < frames.length; i += chunkSize) chunks.push(compactFrames(frames.slice(i, i + chunkSize)));
    return chunks;
}

function compactFrames(frames) {
    const parts = [];
    let start = frames[0];
    for (let i = 0; i < frames.length; i++) {
        if (i + 1 === frames.length || frames[i + 1] !== frames[i] + 1) {
            parts.push(start === frames[i] ? String(start) : start + "-" + frames[i]);
            start = frames[i + 1];
        }
    }
    return parts.join(",");
}
