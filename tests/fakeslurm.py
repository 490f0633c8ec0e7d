"""A stand-in for SLURM's ``sbatch``, ``srun`` and ``sacct`` on one machine, enough for
submitit's SLURM executor: ``sbatch`` runs each job (or each element of a job array) in the
background, ``srun`` starts one process per task with the variables SLURM gives its tasks
(``SLURM_PROCID``, ``SLURM_NTASKS``, ...), and ``sacct`` reports the jobs' states.

``install(bin_dir, state_dir)`` writes the three commands into ``bin_dir``; put it first on
``PATH`` and set ``FAKE_SLURM_DIR=state_dir``.
"""

from __future__ import annotations

import sys
from pathlib import Path

SBATCH = r'''
import os, random, re, subprocess, sys
from pathlib import Path

state = Path(os.environ["FAKE_SLURM_DIR"])
text = Path(sys.argv[-1]).read_text()  # submitit moves the file once it has the job id
opts = dict(re.findall(r"^#SBATCH --([\w-]+)=?(.*)$", text, re.M))
counter = state / "next_id"
job = int(counter.read_text()) if counter.exists() else random.randint(1000, 8999)
counter.write_text(str(job + 1))
script = state / f"{job}.sh"
script.write_text(text)
array = opts.get("array")
indices = range(int(array.split("%")[0].split("-")[1]) + 1) if array else [None]
parallel = int(array.split("%")[1]) if array and "%" in array else len(indices)
tasks = int(opts.get("ntasks-per-node", 1)) * int(opts.get("nodes", 1))
runs = []
for i in indices:
    name = f"{job}_{i}" if i is not None else str(job)
    env = {
        **os.environ,
        "SLURM_JOB_ID": str(job if i is None else job * 10 + i),
        "SLURM_JOB_NAME": opts.get("job-name", "job"),
        "SLURM_NTASKS": str(tasks),
        "SLURM_NTASKS_PER_NODE": opts.get("ntasks-per-node", "1"),
        "SLURM_NNODES": opts.get("nodes", "1"),
        "SLURM_JOB_NUM_NODES": opts.get("nodes", "1"),
        "SLURM_NODEID": "0",
        "SLURM_NODELIST": "localhost",
        "SLURM_JOB_NODELIST": "localhost",
        "SLURM_SUBMIT_DIR": os.getcwd(),
    }
    if i is not None:
        env.update(SLURM_ARRAY_JOB_ID=str(job), SLURM_ARRAY_TASK_ID=str(i))
    runs.append((name, env))
(state / f"{job}.jobs").write_text(" ".join(n for n, _ in runs))
# one background runner takes the jobs `parallel` at a time, as SLURM would
runner = f"""
import subprocess, sys, json
from pathlib import Path
state = Path({str(state)!r})
runs = json.loads(sys.argv[1])
for name, env in runs:
    (state / f"{{name}}.state").write_text("PENDING")
for k in range(0, len(runs), {parallel}):
    procs = []
    for name, env in runs[k:k + {parallel}]:
        (state / f"{{name}}.state").write_text("RUNNING")
        procs.append((name, subprocess.Popen(["bash", {str(script)!r}], env=env)))
    for name, p in procs:
        (state / f"{{name}}.state").write_text("COMPLETED" if p.wait() == 0 else "FAILED")
"""
import json
with open(state / f"{job}.log", "ab") as log:  # not sbatch's stdout, which submitit reads
    subprocess.Popen(
        [sys.executable, "-c", runner, json.dumps(runs)],
        start_new_session=True, stdin=subprocess.DEVNULL, stdout=log, stderr=log,
    )
print(f"Submitted batch job {job}")
'''

SRUN = r"""
import os, subprocess, sys

args = sys.argv[1:]
out = err = None
while args and args[0].startswith("--"):
    flag = args.pop(0)
    if flag in ("--output", "--error"):
        value = args.pop(0)
        if flag == "--output":
            out = value
        else:
            err = value

def path(pattern, task):
    job = os.environ["SLURM_JOB_ID"]
    return (
        pattern.replace("%A", os.environ.get("SLURM_ARRAY_JOB_ID", job))
        .replace("%a", os.environ.get("SLURM_ARRAY_TASK_ID", "0"))
        .replace("%j", job)
        .replace("%t", str(task))
    )

n = int(os.environ.get("SLURM_NTASKS", "1"))
procs = []
for task in range(n):
    env = {**os.environ, "SLURM_PROCID": str(task), "SLURM_LOCALID": str(task),
           "SLURM_STEP_ID": "0", "SLURM_STEPID": "0"}
    stdout = open(path(out, task), "a") if out else None
    stderr = open(path(err, task), "a") if err else None
    procs.append(subprocess.Popen(args, env=env, stdout=stdout, stderr=stderr))
sys.exit(max(p.wait() for p in procs))
"""

SACCT = r"""
import os, sys
from pathlib import Path

state = Path(os.environ["FAKE_SLURM_DIR"])
ids = [sys.argv[i + 1] for i, a in enumerate(sys.argv) if a == "-j"]
print("JobID|State|NodeList")
for job in ids:
    listing = state / f"{job}.jobs"
    for name in (listing.read_text().split() if listing.exists() else []):
        f = state / f"{name}.state"
        print(f"{name}|{f.read_text() if f.exists() else 'PENDING'}|localhost")
"""


def install(bin_dir: Path, state_dir: Path) -> None:
    bin_dir.mkdir(parents=True, exist_ok=True)
    state_dir.mkdir(parents=True, exist_ok=True)
    for name, body in (("sbatch", SBATCH), ("srun", SRUN), ("sacct", SACCT)):
        f = bin_dir / name
        f.write_text(f"#!{sys.executable}\n{body}")
        f.chmod(0o755)
