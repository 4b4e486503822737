"""Run every fault case through the real command line and print the Markdown table of docs/faults.md.

    python tests/fault_table.py > /tmp/table.md      (about two minutes on a laptop CPU)

Bad inputs come from ``test_faults.BAD_INPUTS``; the runtime faults (damaged cache artifacts,
kills, Ctrl-C, concurrent bakes) repeat what tests/test_faults*.py do and report what they saw.
"""

from __future__ import annotations

import json
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from conftest import TINY, ledge_tower  # noqa: E402
from test_faults import BAD_INPUTS, ROOT, _damage, bad_input_argv, run_cli  # noqa: E402
from test_faults_kill import consistent_set, hidden_leftovers, start_bake, visible_files  # noqa: E402


def cell(text: str) -> str:
    return text.replace("|", "\\|").replace("\n", " ").strip()


def left_on_disk(out: Path, cache: Path) -> str:
    parts = []
    if out.exists():
        files = visible_files(out)
        parts.append(f"-o: {len(files)} file(s)" + (f", {len(hidden_leftovers(out))} hidden" if hidden_leftovers(out) else ""))
    else:
        parts.append("-o not created")
    artifacts = len(list(cache.glob("*/*/*.npz"))) if cache.exists() else 0
    parts.append(f"cache: {artifacts} artifact(s)")
    return "; ".join(parts)


def bad_input_rows(root: Path):
    for name in BAD_INPUTS:
        folder = root / f"case{abs(hash(name)) % 10**8}"
        folder.mkdir()
        argv, _, out = bad_input_argv(name, folder)
        proc = run_cli(argv)
        message = proc.stderr.strip().splitlines()[-1] if proc.stderr.strip() else "(none)"
        lines = len(proc.stderr.strip().splitlines())
        yield (name, message if lines <= 1 else f"{message} ({lines} lines)", proc.returncode,
               left_on_disk(out, folder / "cache"))


def stage_status(out: Path) -> dict:
    return {s["name"]: s for s in json.loads((out / "bake.json").read_text())["stages"]}


def runtime_rows(root: Path):
    model = ledge_tower(root / "tower.obj")
    out, cache = root / "out", root / "cache"
    t0 = time.perf_counter()
    proc = start_bake(model, out, cache)
    _, err = proc.communicate(timeout=300)
    assert proc.returncode == 0, err
    full = time.perf_counter() - t0           # kill times below are fractions of these durations
    report = stage_status(out)
    t0 = time.perf_counter()
    proc = start_bake(model, out, cache, "--seed", "1")
    proc.communicate(timeout=300)
    rebake = time.perf_counter() - t0

    from stainbake.cache import Cache

    for stage, how, extra in [("simulate", "byte flip", ["--set", "accumulate.blur=0.6"]),
                              ("voxelize", "truncated", ["--set", "accumulate.blur=0.6"]),
                              ("export", "zeroed", []),
                              ("voxelize", "zeroed", [])]:
        c2 = root / f"cache_{stage}_{how.replace(' ', '_')}"
        shutil.copytree(cache, c2)
        _damage(Cache(c2).path(stage, report[stage]["key"]), how)
        o2 = root / f"out_{c2.name}"
        p = subprocess.run([sys.executable, "-m", "stainbake.cli", str(model), "-o",
                            str(o2), "--cache-dir", str(c2), *TINY, *extra], capture_output=True, text=True, cwd=ROOT)
        row = stage_status(o2)[stage]
        note = f"bake.json: {stage} {row['status']}" + (f" ({row['reason']})" if row["reason"] else "")
        if not extra and stage == "voxelize":
            note += " — not read by this rerun (all later stages hit)"
        yield (f"cache artifact {how} ({stage})", note, p.returncode, left_on_disk(o2, c2))

    c3 = root / "cache_verify"
    shutil.copytree(cache, c3)
    _damage(Cache(c3).path("simulate", report["simulate"]["key"]), "byte flip")
    v = run_cli(["cache", "verify", "--cache-dir", str(c3)])
    yield ("`cache verify` with a damaged artifact", v.stdout.strip().splitlines()[0], v.returncode, "unchanged")
    v = run_cli(["cache", "verify", "--remove-bad", "--cache-dir", str(c3)])
    yield ("`cache verify --remove-bad`", v.stdout.strip().splitlines()[-1], v.returncode,
           f"damaged artifact removed; cache: {len(list(c3.glob('*/*/*.npz')))} artifact(s)")

    # Ctrl-C during simulate
    o4, c4 = root / "out_int", root / "cache_int"
    p = start_bake(model, o4, c4)
    while not list((c4 / "voxelize").glob("*/*.npz")):
        time.sleep(0.02)
    time.sleep(0.3)
    p.send_signal(signal.SIGINT)
    _, err = p.communicate(timeout=60)
    finished = sorted({q.parent.parent.name for q in c4.glob("*/*/*.npz")})
    yield ("SIGINT (Ctrl-C) during simulate", err.strip(), p.returncode,
           f"{left_on_disk(o4, c4)} ({', '.join(finished)})")
    p = subprocess.run([sys.executable, "-m", "stainbake.cli", str(model), "-o", str(o4), "--cache-dir", str(c4),
                        *TINY], capture_output=True, text=True, cwd=ROOT)
    st = stage_status(o4)
    yield ("rerun after Ctrl-C", ", ".join(f"{k} {v['status']}" for k, v in st.items()), p.returncode,
           left_on_disk(o4, c4))

    # kills during a rebake with other settings
    for sig, fraction in [(signal.SIGKILL, 0.3), (signal.SIGKILL, 0.7), (signal.SIGINT, 0.4), (signal.SIGINT, 0.8)]:
        delay = round(fraction * rebake, 2)
        before = visible_files(out)
        p = start_bake(model, out, cache, "--seed", str(int(delay * 10)))
        time.sleep(delay)
        p.send_signal(sig)
        _, err = p.communicate(timeout=120)
        after = visible_files(out)
        state = "old files intact" if after == before else (
            "new set complete" if not consistent_set(out, cache) else f"MIXED: {consistent_set(out, cache)}")
        v = run_cli(["cache", "verify", "--cache-dir", str(cache)])
        if sig == signal.SIGKILL:
            message = "(none: SIGKILL cannot be caught)" + (
                "; multiprocessing's resource_tracker warns of leaked semaphores" if "resource_tracker" in err else "")
        else:
            message = err.strip().splitlines()[-1] if err.strip() else "(none)"
        yield (f"{sig.name} {delay} s into a {rebake:.1f} s rebake (other seed) into the same -o", message, p.returncode,
               f"{state}; {len(hidden_leftovers(out))} hidden staging folder(s); "
               f"{len(list(cache.rglob('.*.tmp')))} hidden cache .tmp; cache verify exit {v.returncode}")

    # a terminal's Ctrl-C: SIGINT to the whole process group (the bake and its worker)
    import os

    for i, fraction in enumerate((0.2, 0.35, 0.5, 0.65, 0.8)):
        delay = round(fraction * full, 2)
        o6, c6 = root / f"out_pg{i}", root / f"cache_pg{i}"
        p = subprocess.Popen([sys.executable, "-m", "stainbake.cli", str(model), "-o", str(o6), "--cache-dir", str(c6),
                              *TINY], cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                             start_new_session=True)
        time.sleep(delay)
        sent = time.time()
        os.killpg(p.pid, signal.SIGINT)
        _, err = p.communicate(timeout=120)
        done_before = (o6 / "bake.json").exists() and (o6 / "bake.json").stat().st_mtime < sent
        lines = err.strip().splitlines()
        message = (lines[-1] if lines else "(none)") + (f" ({len(lines)} lines, with a traceback)"
                                                       if "Traceback" in err else "")
        if p.returncode == 0 and not done_before:
            message += " — the interrupt was ignored, the bake ran to the end"
        elif done_before:
            message += " — the bake had finished before the signal"
        yield (f"Ctrl-C to the process group {delay} s into a {full:.1f} s bake", message, p.returncode, left_on_disk(o6, c6))

    # two bakes at once on one cache
    c5 = root / "cache_two"
    procs = [start_bake(model, root / f"out_two{i}", c5) for i in range(2)]
    codes = [(q.communicate(timeout=300), q.returncode)[1] for q in procs]
    v = run_cli(["cache", "verify", "--cache-dir", str(c5)])
    same = (root / "out_two0" / "tower.glb").read_bytes() == (root / "out_two1" / "tower.glb").read_bytes()
    yield ("two bakes of the same model at once, one cache", f"exit codes {codes}; identical glb: {same}",
           max(codes), f"cache verify exit {v.returncode}, {len(list(c5.rglob('*.tmp')))} .tmp left")


def main() -> int:
    root = Path(tempfile.mkdtemp(prefix="stainbake-faults-"))
    try:
        print("| fault | message / observation | exit | left on disk |")
        print("|---|---|---|---|")
        for rows in (bad_input_rows(root), runtime_rows(root)):
            for name, message, code, disk in rows:
                message = message.replace(str(root), "<tmp>")
                print(f"| {cell(name)} | {cell(message)} | {code} | {cell(disk)} |", flush=True)
    finally:
        shutil.rmtree(root, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
