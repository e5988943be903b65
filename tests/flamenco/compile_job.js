// Runs a Flamenco job compiler script the way Flamenco Manager does, against a small fake of the
// author API as Flamenco's documentation defines it (JOB_TYPE, compileJob(job), job.settings,
// job.addTask, author.Task(name, type), author.Command(name, parameters), task.addCommand,
// task.addDependency, print), and checks what the script does with it.
//   node compile_job.js SCRIPT 'SETTINGS_JSON'   -> prints {"job_type": ..., "tasks": [...]} as JSON
// Settings missing from SETTINGS_JSON get the JOB_TYPE defaults; a required one missing is an error,
// as on submission. Exit 1 with one line on stderr when the script throws or misuses the API.
"use strict";
const fs = require("fs");
const vm = require("vm");

const SETTING_TYPES = { string: "string", int32: "number", float: "number", bool: "boolean" };
// Worker commands and the parameter types the commands documentation gives them.
const COMMANDS = {
    exec: { exe: "string", args: "string[]" },
    "blender-render": { exe: "string", exeArgs: "string", argsBefore: "string[]", blendfile: "string", args: "string[]" },
    "frames-to-video": { exe: "string", exeArgs: "string", fps: "number", inputGlob: "string", outputFile: "string",
                         argsBefore: "string[]", args: "string[]" },
    echo: { message: "string" },
    sleep: { duration_in_seconds: "number" },
};

function fail(msg) {
    process.stderr.write("compile_job: " + msg + "\n");
    process.exit(1);
}

function checkParam(cmd, key, value, want) {
    const ok = want === "string[]" ? Array.isArray(value) && value.every((v) => typeof v === "string")
                                   : typeof value === want;
    if (!ok) fail("command '" + cmd + "': parameter '" + key + "' must be " + want + ", got " + JSON.stringify(value));
}

const commandMark = Symbol("command"), taskMark = Symbol("task");
const author = {
    Task(name, type) {
        if (typeof name !== "string" || !name) fail("author.Task: the name must be a non-empty string");
        if (typeof type !== "string" || !type) fail("author.Task(" + name + "): the type must be a non-empty string");
        const task = { [taskMark]: true, name, type, commands: [], dependencies: [],
            addCommand(cmd) {
                if (!cmd || !cmd[commandMark]) fail("task '" + name + "': addCommand takes an author.Command");
                task.commands.push(cmd);
            },
            addDependency(other) {
                if (!other || !other[taskMark]) fail("task '" + name + "': addDependency takes an author.Task");
                task.dependencies.push(other);
            } };
        return task;
    },
    Command(name, parameters) {
        const spec = COMMANDS[name];
        if (!spec) fail("author.Command: no Worker command named '" + name + "'");
        for (const [k, v] of Object.entries(parameters || {})) {
            if (!(k in spec)) fail("command '" + name + "': unknown parameter '" + k + "'");
            checkParam(name, k, v, spec[k]);
        }
        return { [commandMark]: true, name, parameters };
    },
};

const [scriptPath, settingsJson] = process.argv.slice(2);
const context = vm.createContext({ author, print: (...a) => process.stderr.write(a.join(" ") + "\n") });
try {
    vm.runInContext(fs.readFileSync(scriptPath, "utf8") + "\n;globalThis.__JOB_TYPE = JOB_TYPE;", context,
                    { filename: scriptPath });
} catch (e) {
    fail("loading " + scriptPath + ": " + e.message);
}
const jobType = context.__JOB_TYPE;
if (!jobType || typeof jobType.label !== "string" || !Array.isArray(jobType.settings)) fail("JOB_TYPE needs a label and settings");
if (typeof context.compileJob !== "function") fail("the script defines no compileJob(job)");
const given = JSON.parse(settingsJson || "{}");
const settings = {};
const keys = new Set();
for (const s of jobType.settings) {
    if (typeof s.key !== "string" || keys.has(s.key)) fail("JOB_TYPE setting without a unique key: " + JSON.stringify(s));
    keys.add(s.key);
    if (!(s.type in SETTING_TYPES)) fail("setting '" + s.key + "': unknown type '" + s.type + "'");
    if ("default" in s && typeof s.default !== SETTING_TYPES[s.type]) fail("setting '" + s.key + "': default of the wrong type");
    if (s.key in given) settings[s.key] = given[s.key];
    else if ("default" in s) settings[s.key] = s.default;
    else if (s.required) fail("setting '" + s.key + "' is required");
}
for (const k of Object.keys(given)) if (!keys.has(k)) fail("setting '" + k + "' is not in JOB_TYPE");

const added = [];
const job = { settings, metadata: {}, addTask(task) {
    if (!task || !task[taskMark]) fail("job.addTask takes an author.Task");
    if (added.some((t) => t.name === task.name)) fail("two tasks named '" + task.name + "'");
    added.push(task);
} };
try {
    context.compileJob(job);
} catch (e) {
    fail("compileJob: " + e.message);
}
for (const t of added) {
    if (t.commands.length === 0) fail("task '" + t.name + "' has no command");
    for (const d of t.dependencies) {
        if (!added.includes(d)) fail("task '" + t.name + "' depends on '" + d.name + "', which is not in the job");
        if (added.indexOf(d) >= added.indexOf(t)) fail("task '" + t.name + "' depends on the later task '" + d.name + "'");
    }
}
process.stdout.write(JSON.stringify({
    job_type: { label: jobType.label, settings: jobType.settings.map((s) => s.key) },
    tasks: added.map((t) => ({ name: t.name, type: t.type, dependencies: t.dependencies.map((d) => d.name),
                               commands: t.commands.map((c) => ({ name: c.name, parameters: c.parameters })) })),
}) + "\n");
