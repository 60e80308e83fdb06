#!/usr/bin/env python3
"""The fault campaign: flywheel as a crashing machine and a hostile user meet it.

    python3 tests/faults/campaign.py [--flywheel PATH] [--kills N] [--seed S]

Four parts, each against the real binary in fresh temporary stores:

1. kills: N SIGKILLs of `flywheel run` at random moments of a pipeline with a checkpointed
   `command` stage whose writer is a background child of `sh`, a checkpointed `steps` stage
   and a small world-model training; after every kill the store must show no partial artifact
   and no process of the killed run may live on; the run is then resumed until it completes,
   and the final artifacts must be byte-identical to an uninterrupted run's.
2. gc: `flywheel gc` in a loop beside three runs with different `--set` values on one store;
   every run must exit 0.
3. checkpoints: a training killed mid-way, its checkpoint damaged (garbage state.json, a
   truncated and a missing weights file); the resume must exit 0.
4. bad inputs: every parameter of every stage kind given a value of the wrong type (from
   `flywheel schema`), unknown keys, out-of-range values, broken YAML, bad `--set`s, bad
   command lines and bad trajectory tables: each must exit 2 within 30 s, name what is wrong,
   never panic, and leave no staging directory behind.

Prints one line per part and exits 1 if any case failed (listing them). Needs a release
build (`cargo build --release`; default binary: $CARGO_TARGET_DIR or target/, release/flywheel)
and pyarrow (tests/python/requirements.txt) for the bad tables.
"""

import argparse
import json
import os
import random
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
BASE = ROOT / "tests" / "faults" / "base.yaml"
TIMEOUT = 30

failures = []


def fail(part, message):
    failures.append(f"{part}: {message}")


def flywheel_path(given):
    if given:
        return Path(given)
    target = Path(os.environ.get("CARGO_TARGET_DIR", ROOT / "target"))
    return target / "release" / "flywheel"


def run(fw, args, cwd, timeout=TIMEOUT):
    try:
        p = subprocess.run(
            [str(fw), *args], cwd=cwd, capture_output=True, text=True, timeout=timeout
        )
        return p.returncode, p.stdout, p.stderr
    except subprocess.TimeoutExpired:
        return None, "", "timed out"


def artifacts(store):
    """stage/fingerprint -> {output: digest} of every committed artifact."""
    out = {}
    for stage in sorted(Path(store).iterdir()):
        if stage.name.startswith(".") or stage.name == "runs" or not stage.is_dir():
            continue
        for fp in sorted(stage.iterdir()):
            if fp.name.startswith("."):
                continue
            manifest = fp / "manifest.json"
            if not manifest.is_file():
                out[f"{stage.name}/{fp.name}"] = "PARTIAL"
                continue
            m = json.loads(manifest.read_text())
            out[f"{stage.name}/{fp.name}"] = {
                k: v["digest"] for k, v in m["outputs"].items()
            }
    return out


KILL_PIPELINE = """\
name: kills
seed: 3
stages:
  lines:
    kind: command
    params:
      outputs: [o]
      run: "f={checkpoint}/lines; (n=$(cat $f 2>/dev/null | wc -l); while [ $n -lt 60 ]; do echo $n >> $f; n=$((n+1)); sleep 0.02; done) & wait; cp $f {outputs.o}"
  count:
    kind: steps
    params: {steps: 40, checkpoint_every: 5, sleep_ms: 20}
  c:
    kind: collect
    params: {task: push, image_size: 16, behaviours: [{policy: noisy, std: 0.3, episodes: 4}, {policy: random, episodes: 2}]}
  w:
    kind: train_world_model
    inputs: {data: c.data}
    params: {steps: 60, checkpoint_every: 10, channels: [8, 16], cond_dim: 8}
"""


def live_writers(marker):
    """Processes whose command line holds `marker` (the killed run's children)."""
    out = subprocess.run(["ps", "-eo", "pid,args"], capture_output=True, text=True).stdout
    return [line for line in out.splitlines() if marker in line and "ps -eo" not in line]


def part_kills(fw, n, rng):
    work = Path(tempfile.mkdtemp(prefix="fw-kills-"))
    (work / "p.yaml").write_text(KILL_PIPELINE)
    code, _, err = run(fw, ["run", "p.yaml", "--store", "ref", "--quiet"], work, timeout=600)
    if code != 0:
        fail("kills", f"the uninterrupted run failed: {err[-500:]}")
        return
    reference = artifacts(work / "ref")
    kills = resumed = survivors = 0
    round_ = 0
    while kills < n:
        round_ += 1
        store = work / f"s{round_}"
        done = False
        while not done and kills < n:
            proc = subprocess.Popen(
                [str(fw), "run", "p.yaml", "--store", str(store), "--quiet"],
                cwd=work,
                stdout=subprocess.DEVNULL,
                stderr=subprocess.DEVNULL,
            )
            time.sleep(rng.uniform(0.05, 2.5))
            if proc.poll() is not None:
                done = proc.returncode == 0
                if not done:
                    fail("kills", f"a run exited {proc.returncode} before its kill")
                    return
                break
            proc.send_signal(signal.SIGKILL)
            proc.wait()
            kills += 1
            time.sleep(0.3)
            partial = [k for k, v in artifacts(store).items() if v == "PARTIAL"]
            if partial:
                fail("kills", f"kill {kills}: partial artifacts visible: {partial}")
            # `sh` dies with flywheel (PR_SET_PDEATHSIG); what it started in the background
            # may outlive both until the next run takes the artifact's lock and ends it
            # (`store::kill_writers`). Counted here, required gone after the resume.
            survivors += bool(live_writers(str(store)))
        # Resume to completion.
        code, _, err = run(fw, ["run", "p.yaml", "--store", str(store), "--quiet"], work, 600)
        resumed += 1
        if code != 0:
            fail("kills", f"resume of {store.name} exited {code}: {err[-500:]}")
            continue
        writers = live_writers(str(store))
        if writers:
            fail("kills", f"{store.name}: writers of killed runs live on after the resume: {writers}")
        got = artifacts(store)
        if got != reference:
            diff = [k for k in set(got) | set(reference) if got.get(k) != reference.get(k)]
            fail("kills", f"{store.name}: artifacts differ from the uninterrupted run: {diff}")
    print(f"kills: {kills} SIGKILLs over {round_} stores, {resumed} resumes, artifacts "
          f"byte-compared with an uninterrupted run; after {survivors} kills a background "
          f"writer outlived flywheel until the resume ended it")
    shutil.rmtree(work, ignore_errors=True)


GC_PIPELINE = """\
name: gcloop
stages:
  a:
    kind: steps
    params: {steps: 30, checkpoint_every: 3, sleep_ms: 30}
  b:
    kind: command
    inputs: {a: a.out}
    params: {run: "cat {inputs.a} > {outputs.o}; echo {params.v} >> {outputs.o}", outputs: [o], v: "0"}
"""


def part_gc(fw):
    work = Path(tempfile.mkdtemp(prefix="fw-gc-"))
    (work / "p.yaml").write_text(GC_PIPELINE)
    # Staggered, so that gc also runs between them and on the artifacts they just committed.
    runs = []
    loops = refused = 0
    for v in range(3):
        runs.append(subprocess.Popen(
            [str(fw), "run", "p.yaml", "--store", "s", "--quiet", "--set", f"b.params.v={v}",
             "--set", f"a.params.steps={30 + v}"],
            cwd=work, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
        ))
        for _ in range(10):
            code, _, err = run(fw, ["gc", "p.yaml", "--store", "s"], work)
            loops += 1
            # Refusals: beside a live run; before the first run has made (and marked) the store.
            refusal = (code == 1 and "while a run is live" in err) or (
                code == 2 and ("no such directory" in err or "not a flywheel store" in err))
            refused += int(refusal)
            if code != 0 and not refusal:
                fail("gc", f"gc exited {code}: {err[-300:]}")
            time.sleep(0.1)
    while any(r.poll() is None for r in runs):
        code, _, err = run(fw, ["gc", "p.yaml", "--store", "s"], work)
        loops += 1
        if code == 1 and "removes nothing while a run is live" in err:
            refused += 1  # what gc must do beside a live run
        elif code != 0:
            fail("gc", f"gc exited {code}: {err[-300:]}")
        time.sleep(0.05)
    for r in runs:
        err = r.stderr.read()
        if r.returncode != 0:
            fail("gc", f"a run beside gc exited {r.returncode}: {err[-500:]}")
    # Once they are done gc may remove what p.yaml (without the --set values) does not use;
    # what the last run used stays, and a fresh run of it is all cached.
    code, _, err = run(fw, ["gc", "p.yaml", "--store", "s"], work)
    if code != 0:
        fail("gc", f"gc after the runs exited {code}: {err[-300:]}")
    print(f"gc: {loops} gc runs beside 3 runs on one store ({refused} refused: a run was "
          f"live, or the store not made yet), every run exit 0")
    shutil.rmtree(work, ignore_errors=True)


CKPT_PIPELINE = """\
name: ckpt
stages:
  c:
    kind: collect
    params: {task: push, image_size: 16, behaviours: [{policy: random, episodes: 2}]}
  w:
    kind: train_world_model
    inputs: {data: c.data}
    params: {steps: 400, checkpoint_every: 10, channels: [8, 16], cond_dim: 8}
"""


def part_checkpoints(fw):
    damages = {
        "garbage state.json": lambda d: (d / "state.json").write_text("{not json"),
        "truncated weights": lambda d: [
            f.write_bytes(f.read_bytes()[: max(1, f.stat().st_size // 3)])
            for f in d.glob("*.bpk")
        ],
        "missing weights": lambda d: [f.unlink() for f in d.glob("model*.bpk")],
    }
    for name, damage in damages.items():
        work = Path(tempfile.mkdtemp(prefix="fw-ckpt-"))
        (work / "p.yaml").write_text(CKPT_PIPELINE)
        proc = subprocess.Popen([str(fw), "run", "p.yaml", "--store", "s", "--quiet"], cwd=work,
                                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        deadline = time.time() + 120
        ckpt = None
        while time.time() < deadline and ckpt is None:
            found = list((work / "s" / "w").glob(".ckpt-*/state.json")) if (work / "s" / "w").is_dir() else []
            ckpt = found[0].parent if found else None
            time.sleep(0.1)
        time.sleep(0.5)
        proc.send_signal(signal.SIGKILL)
        proc.wait()
        if ckpt is None:
            fail("checkpoints", f"{name}: no checkpoint appeared")
            continue
        damage(ckpt)
        code, _, err = run(fw, ["run", "p.yaml", "--store", "s", "--quiet"], work, 600)
        if code != 0:
            fail("checkpoints", f"{name}: the resume exited {code}: {err[-400:]}")
        shutil.rmtree(work, ignore_errors=True)
    print(f"checkpoints: {len(damages)} kinds of damage, each resumed")


def schema_cases(fw, work):
    """(description, args, must_mention) for a wrong-typed value of every parameter."""
    code, out, _ = run(fw, ["schema"], work)
    schema = json.loads(out)
    defs = schema["$defs"]
    import re
    base = BASE.read_text()
    stages = re.findall(r"^  (\w+):\n    kind: (\w+)", base, re.M)
    cases = []
    for stage, kind in stages:
        name = "".join(p.capitalize() for p in kind.split("_")) + "Params"
        props = defs.get(name, {}).get("properties", {})
        if kind != "command":  # a command's extra params are its `{params.NAME}` values
            cases.append((f"{kind}: unknown key", ["--set", f"{stage}.params.no_such_key=1"],
                          "no_such_key"))
        for key, prop in props.items():
            variants = [prop] + prop.get("anyOf", []) + prop.get("oneOf", [])
            types = set()
            for v in variants:
                t = v.get("type")
                types.update(t if isinstance(t, list) else [t] if t else [])
                if "$ref" in v or "enum" in v:
                    types.add("enum")
            types.discard("null")
            if not types:
                continue
            if "integer" in types:
                bad = ["-1", "x"]
            elif "number" in types:
                bad = ["x", "[1]"]
            elif "boolean" in types:
                bad = ["3"]
            elif "string" in types:
                bad = ["{a: 1}"]
            elif "array" in types:
                bad = ["5"]
            elif "enum" in types:
                bad = ["no_such_variant"]
            elif "object" in types:
                bad = ["5"]
            else:
                continue
            for value in bad:
                cases.append((f"{kind}.{key}={value}", ["--set", f"{stage}.params.{key}={value}"], key))
    return cases


VALUE_CASES = [
    # (override, what the error must name)
    ("w.params.lr=-1", "lr"), ("w.params.lr=0", "lr"), ("w.params.action_bins=0", "action_bins"),
    ("w.params.micro_batches=0", "micro_batches"), ("w.params.channels=[]", "channels"),
    ("w.params.channels=[7]", "channels"), ("w.params.steps=0", "steps"),
    ("w.params.batch_size=0", "batch_size"), ("w.params.ema_decay=1", "ema_decay"),
    ("w.params.context_frames=0", "context_frames"), ("r.params.steps=0", "steps"),
    ("p.params.steps=0", "steps"), ("f.params.iterations=0", "iterations"),
    ("f.params.lr=-1", "lr"), ("f.params.starts=0", "starts"), ("f.params.horizon=0", "horizon"),
    ("e.params.episodes=0", "episodes"), ("h.params.repeat=18446744073709551615", "repeat"),
    ("s.params.sleep_ms=18446744073709551615", "sleep_ms"),
    ("c.params.behaviours=[]", "behaviours"), ("c.params.image_size=0", "image_size"),
    ("c.params.behaviours=[{policy: noisy, std: -1, episodes: 2}]", "std"),
    ("m.params.horizons=[]", "horizons"), ("seed=-1", "seed"), ("nostage.params.x=1", "nostage"),
    ("c.kind=echo", "c.kind"), ("c.params=5", "c.params"), ("w.params.lr=", "lr"),
]

YAML_CASES = [
    ("empty file", ""),
    ("not a mapping", "- 1\n- 2\n"),
    ("no stages", "name: a\n"),
    ("duplicate key", "name: a\nname: b\nstages: {}\n"),
    ("tab indentation", "name: a\nstages:\n\tx: {kind: echo}\n"),
    ("unclosed flow", "name: a\nstages: {x: {kind: echo\n"),
    ("unknown kind", "name: a\nstages:\n  x: {kind: nope}\n"),
    ("missing kind", "name: a\nstages:\n  x: {params: {}}\n"),
    ("unknown top key", "name: a\nstagez: {}\n"),
    ("bad input reference", "name: a\nstages:\n  x: {kind: concat, inputs: {a: nowhere.out}}\n"),
    ("bad output port", "name: a\nstages:\n  y: {kind: echo, params: {text: t}}\n  x: {kind: concat, inputs: {a: y.nope}}\n"),
    ("cycle", "name: a\nstages:\n  x: {kind: concat, inputs: {a: y.out}}\n  y: {kind: concat, inputs: {a: x.out}}\n"),
    ("self input", "name: a\nstages:\n  x: {kind: concat, inputs: {a: x.out}}\n"),
    ("missing file input", "name: a\nstages:\n  x: {kind: concat, inputs: {a: 'file:/no/such/file'}}\n"),
    ("deep nesting", "name: a\nstages:\n  x: {kind: echo, params: {text: " + "[" * 70 + "]" * 70 + "}}\n"),
    ("bad seed", "name: a\nseed: minus\nstages: {}\n"),
    ("stage name with slash", "name: a\nstages:\n  x/y: {kind: echo, params: {text: t}}\n"),
    ("dotted stage name", "name: a\nstages:\n  ..: {kind: echo, params: {text: t}}\n"),
    ("rounds of unknown stage", "name: a\nstages:\n  x: {kind: echo, params: {text: t}}\nrounds: {count: 2, stages: [nope]}\n"),
    ("rounds count zero", "name: a\nstages:\n  x: {kind: echo, params: {text: t}}\nrounds: {count: 0, stages: [x]}\n"),
    ("placeholder of a missing param", "name: a\nstages:\n  x: {kind: command, params: {run: 'echo {params.nope}', outputs: [o]}}\n"),
    ("non-UTF-8 bytes", b"name: \xff\xfe\nstages: {}\n"),
]

CLI_CASES = [
    ["run"], ["run", "no-such.yaml"], ["run", "."], ["run", "BASE", "--jobs", "0"],
    ["run", "BASE", "--only", "nope"], ["run", "BASE", "--from", "nope"],
    ["run", "BASE", "--force", "nope"], ["run", "BASE", "--set", "noequals"],
    ["run", "BASE", "--set", "=1"], ["run", "BASE", "--no-such-flag"],
    ["run", "BASE", "--store", "FILE"], ["plan", "BASE", "--store", "FILE"],
    ["explain", "BASE", "nope"], ["gc", "--store", "FILE"], ["gc", "--store", "PLAIN"],
    ["inspect", "no-such.parquet"], ["inspect", "FILE"],
    ["ingest", "--format", "parquet", "no-such.parquet", "--out", "o.parquet"],
    ["ingest", "--format", "lerobot", ".", "--out", "o.parquet"],
    ["ingest", "--format", "mcap", "FILE", "--out", "o.parquet"],
    ["ingest", "--format", "mcap", "FILE", "--map", "nokey", "--out", "o.parquet"],
    ["ingest", "--format", "parquet", "FILE", "--image-size", "0x0", "--out", "o.parquet"],
    ["export", "no-such", "--format", "lerobot", "--out", "x"],
    ["view", "nope", "--print", "--store", "PLAIN"], ["report", "nope", "--store", "PLAIN"],
    ["nosuchcommand"],
    ["plan", "BASE", "--set", "f.params.dynamics=simulator", "--set", "f.params.judge=pixels"],
]


def bad_tables(fw, work):
    """Trajectory tables that are wrong: (description, path). Needs pyarrow."""
    try:
        import pyarrow as pa
        import pyarrow.parquet as pq
    except ImportError:
        fail("bad inputs", "pyarrow is missing: pip install -r tests/python/requirements.txt")
        return []
    (work / "c.yaml").write_text(
        "name: c\nstages:\n  c:\n    kind: collect\n    params: {task: push, image_size: 16, "
        "behaviours: [{policy: random, episodes: 2}]}\n")
    code, _, err = run(fw, ["run", "c.yaml", "--store", "cs", "--quiet"], work, 300)
    if code != 0:
        fail("bad inputs", f"collect for the bad tables failed: {err[-300:]}")
        return []
    good = next((work / "cs" / "c").glob("*/data/trajectories.parquet"))
    table = pq.read_table(good)
    meta = table.schema.metadata
    out = []

    def write(name, t, metadata=True):
        path = work / f"{name.replace(' ', '_')}.parquet"
        pq.write_table(t.replace_schema_metadata(meta if metadata else {}), path)
        out.append((name, path))

    write("zero rows", table.slice(0, 0))
    write("one frame", table.slice(0, 1))
    write("reversed rows", table.take(list(range(table.num_rows - 1, -1, -1))))
    n = table.num_rows
    half = n // 2
    write("interleaved episodes", table.take([0] + list(range(half, n)) + list(range(1, half))))
    actions = table.column("action").to_pylist()
    actions[1] = [float("nan")] * len(actions[1])
    write("NaN action", table.set_column(table.schema.get_field_index("action"), "action",
                                         pa.array(actions, type=table.schema.field("action").type)))
    rewards = table.column("next.reward").to_pylist()
    rewards[2] = float("inf")
    write("infinite reward", table.set_column(table.schema.get_field_index("next.reward"),
                                              "next.reward", pa.array(rewards, pa.float32())))
    write("no metadata", table, metadata=False)
    write("missing column", table.drop(["action"]))
    path = work / "garbage.parquet"
    path.write_bytes(b"PAR1 not really parquet")
    out.append(("garbage bytes", path))
    return out


def part_bad_inputs(fw):
    work = Path(tempfile.mkdtemp(prefix="fw-bad-"))
    shutil.copy(BASE, work / "base.yaml")
    (work / "FILE").write_text("a plain file\n")
    (work / "PLAIN").mkdir()
    (work / "PLAIN" / "notes.txt").write_text("not a store\n")
    code, _, err = run(fw, ["plan", "base.yaml", "--store", "st"], work)
    if code != 0:
        fail("bad inputs", f"the base pipeline does not plan: {err}")
        return
    cases = []
    for desc, args, mention in schema_cases(fw, work):
        cases.append((desc, ["plan", "base.yaml", "--store", "st", *args], mention))
    for override, mention in VALUE_CASES:
        cases.append((override, ["plan", "base.yaml", "--store", "st", "--set", override], mention))
    for desc, text in YAML_CASES:
        path = work / f"y{len(cases)}.yaml"
        path.write_bytes(text if isinstance(text, bytes) else text.encode())
        cases.append((f"yaml: {desc}", ["plan", path.name, "--store", "st"], path.name))
    for args in CLI_CASES:
        args = [{"BASE": "base.yaml"}.get(a, a) for a in args]
        cases.append(("cli: " + " ".join(args), args, None))
    for desc, path in bad_tables(fw, work):
        cases.append((f"table: {desc}", ["ingest", "--format", "parquet", str(path), "--out",
                                         str(work / "out.parquet")], path.name))
    # `inspect` is the tool for looking at a table, bad ones included: only a file that is no
    # table at all is its error.
    cases.append(("inspect: garbage bytes", ["inspect", str(work / "garbage.parquet")], None))
    counts = {"exit 2": 0, "panics": 0, "hangs": 0, "wrong exit": 0, "unnamed": 0}
    for desc, args, mention in cases:
        code, out, err = run(fw, args, work)
        if code is None:
            counts["hangs"] += 1
            fail("bad inputs", f"{desc}: hung ({TIMEOUT} s)")
            continue
        if "panicked" in err:
            counts["panics"] += 1
            fail("bad inputs", f"{desc}: panicked: {err[-300:]}")
        if code != 2:
            counts["wrong exit"] += 1
            fail("bad inputs", f"{desc}: exit {code} (want 2): {(err or out)[-300:]}")
            continue
        counts["exit 2"] += 1
        if mention and mention not in err:
            counts["unnamed"] += 1
            fail("bad inputs", f"{desc}: the error does not name `{mention}`: {err.strip()[-300:]}")
    staging = [p for p in work.rglob(".tmp-*")]
    if staging:
        fail("bad inputs", f"staging left behind: {staging}")
    if (work / "st").exists():
        fail("bad inputs", "`plan` created the store")
    if (work / "out.parquet").exists():
        fail("bad inputs", "a refused ingest wrote its output")
    print(f"bad inputs: {len(cases)} cases, " + ", ".join(f"{v} {k}" for k, v in counts.items()))
    shutil.rmtree(work, ignore_errors=True)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--flywheel")
    ap.add_argument("--kills", type=int, default=30)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--only", choices=["kills", "gc", "checkpoints", "bad"], action="append")
    a = ap.parse_args()
    fw = flywheel_path(a.flywheel).resolve()
    if not fw.is_file():
        sys.exit(f"{fw}: no such binary (cargo build --release, or --flywheel PATH)")
    rng = random.Random(a.seed)
    parts = a.only or ["bad", "checkpoints", "gc", "kills"]
    if "bad" in parts:
        part_bad_inputs(fw)
    if "checkpoints" in parts:
        part_checkpoints(fw)
    if "gc" in parts:
        part_gc(fw)
    if "kills" in parts:
        part_kills(fw, a.kills, rng)
    if failures:
        print(f"\n{len(failures)} failures:")
        for f in failures:
            print("  " + f)
        sys.exit(1)
    print("no failures")


if __name__ == "__main__":
    main()
