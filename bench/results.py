"""The results table of the shipped model, generated from the JSON files its evaluations wrote.

Each row reads one file and names the command that wrote it, so the table cannot say more
than was measured, and a rerun of that command changes the table on the next run of this
script:

- ``runs/shipped/test_probe.json``: the planning probe on the test split (``vpc-stack probe``);
- ``runs/shipped/exec_test_perceived.json``: executed success, grounded and fair-raw, with the
  kinematics seeing only the blocks localised in the first frame (``vpc-stack eval --execute``);
- ``runs/shipped/exec_test.json``: the same evaluation before perception-only kinematics (old);
- ``runs/baselines_test.json``: plans without a network through the same pipeline
  (``bench/baselines.py``);
- ``runs/planning_loss/inference_gain_test.json``: the encoder's intention against error
  regression from it (``bench/inference_gain.py``).

    python bench/results.py > docs/results.md     # what docs/results.md holds
    python bench/results.py --write               # writes docs/results.md and README's table
    python bench/results.py --check               # exit 1 if either is stale

The README holds the table between ``<!-- results:begin -->`` and ``<!-- results:end -->``;
``tests/test_results_table.py`` fails when README or docs/results.md differ from this script's
output. Standard library only: it runs in well under a second.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
BEGIN, END = "<!-- results:begin -->", "<!-- results:end -->"
NEAR_POINTS = 20  # a baseline this close to the model (percentage points) is said so in words

# Each file the table reads, with the command that writes it (from docs/ and runs/shipped/TRAINING.md).
COMMANDS = {
    "runs/shipped/test_probe.json": "vpc-stack probe --run runs/shipped --train data/train.h5 --val data/test.h5 "
    "--episodes 50 --threads 2 --json runs/shipped/test_probe.json",
    "runs/shipped/exec_test_perceived.json": "vpc-stack eval --run runs/shipped --data data/test.h5 "
    "--json runs/shipped/exec_test_perceived.json --execute --ground both --batch-episodes 45 --threads 2 --no-progress",
    "runs/shipped/exec_test.json": "vpc-stack eval --run runs/shipped --data data/test.h5 "
    "--json runs/shipped/exec_test.json --execute --ground both --batch-episodes 45 --threads 2 --no-progress",
    "runs/baselines_test.json": "python bench/baselines.py --train data/train.h5 --data data/test.h5 "
    "--episodes 45 --json runs/baselines_test.json",
    "runs/planning_loss/inference_gain_test.json": "python bench/inference_gain.py runs/shipped --data data/test.h5 "
    "--episodes 45 --protocol 1x8x10 --colour-weights 20 --json runs/planning_loss/inference_gain_test.json",
}

# Rows of a superseded measurement: the code that wrote the file (older than today's).
OLD = {"runs/shipped/exec_test.json": "with the code before 7575edf"}


class MissingResult(SystemExit):
    """A file the table needs is absent or lacks a field: the message names it and its command."""


def load(root: Path, rel: str) -> dict:
    path = root / rel
    if not path.is_file():
        raise MissingResult(f"bench/results.py: {rel} is missing; it is written by: {COMMANDS[rel]}")
    with open(path) as f:
        return json.load(f)


def field(d: dict, rel: str, *keys):
    """``d[k0][k1]...``, or a MissingResult naming the file and the path of keys."""
    for k in keys:
        try:
            d = d[k]
        except (KeyError, IndexError, TypeError):
            raise MissingResult(f"bench/results.py: {rel} has no {'/'.join(map(str, keys))}; "
                                f"rerun: {COMMANDS[rel]}") from None
    return d


def count(share: float, n: int) -> str:
    return f"{round(share * n)}/{n}"


def executed(d: dict, rel: str, ground: bool) -> dict:
    for e in field(d, rel, "executed"):
        if e.get("ground") is ground:
            return e
    raise MissingResult(f"bench/results.py: {rel} has no executed row with ground={ground}; rerun: {COMMANDS[rel]}")


def success(e: dict) -> tuple[float, str]:
    """The executed success share of one ``executed`` row and its text (all, seen, unseen)."""
    a, s, u = e["all"], e["seen"], e["unseen"]
    return a["success"], (f"{count(a['success'], a['n'])} stacked (seen {count(s['success'], s['n'])}, "
                          f"unseen {count(u['success'], u['n'])})")


def cmd(rel: str) -> str:
    return f"`{COMMANDS[rel]}`" + (f" {OLD[rel]}" if rel in OLD else "")


def rows(root: Path) -> tuple[list[tuple[str, str, str]], list[str]]:
    """The table's rows (what, result, command) and the sentences said under it."""
    out: list[tuple[str, str, str]] = []
    notes: list[str] = []

    rel = "runs/shipped/test_probe.json"
    p = load(root, rel)
    n, ns, nu = (field(p, rel, k) for k in ("val_start_n", "val_start_n_seen", "val_start_n_unseen"))
    out.append((
        f"plans from 5 observed frames + the goal image, {n} test episodes (default protocol: the encoder's intention)",
        f"order right seen {count(field(p, rel, 'val_start_order_seen'), ns)}, unseen "
        f"{count(field(p, rel, 'val_start_order_unseen'), nu)}; grasp {field(p, rel, 'val_start_grasp_xy_cm'):.2f} cm "
        f"(xy) / {field(p, rel, 'val_start_grasp_z_cm'):.2f} cm (z); encoder swap follows the layout "
        f"{100 * field(p, rel, 'swap_encoder_follows'):.0f} %; colours kept {field(p, rel, 'val_start_colour_kept'):.2f}",
        cmd(rel)))

    rel = "runs/shipped/exec_test_perceived.json"
    d = load(root, rel)
    grounded = executed(d, rel, True)
    model_success, text = success(grounded)
    out.append(("executed, grounded, perception only before execution (45 test episodes)", text, cmd(rel)))
    raw = executed(d, rel, False)
    a = raw["all"]
    out.append((
        "executed, raw plans under the grounded plans' kinematics rules (fair raw), perception only",
        f"{count(a['success'], a['n'])} stacked; {count(a['executed'], a['n'])} executed, "
        f"{a['n'] - round(a['executed'] * a['n'])} refused by the kinematic check", cmd(rel)))

    g = grounded["all"]
    out.append((
        f"attention-window centre to the projected TCP, mean over the {g['n']} test plans (the paper: it tracks the hand)",
        f"{g['attention_mean_px']:.1f} px; a window fixed at the image centre {g['centre_baseline_mean_px']:.1f} px",
        cmd(rel)))

    rel = "runs/shipped/exec_test.json"
    d = load(root, rel)
    g, r = executed(d, rel, True)["all"], executed(d, rel, False)["all"]
    out.append((
        "old: the same, with the true block poses in the kinematics and raw under the default rules",
        f"grounded {count(g['success'], g['n'])}; raw {count(r['success'], r['n'])} stacked, "
        f"{count(r['executed'], r['n'])} executed", cmd(rel)))

    rel = "runs/baselines_test.json"
    b = load(root, rel)
    gaps: dict[str, tuple[float, float]] = {}
    names = {
        "mean": "baseline: the mean demonstration trajectory",
        "nearest": "baseline: the nearest training episode by the goal image",
        "scripted": "baseline: scripted planner (colour perception + the expert; knows the task's rules)",
    }
    for key, what in names.items():
        s = field(b, rel, "summary", key)
        out.append((what, f"{count(s['success'], s['n'])} stacked; goal order right {100 * s['order_right']:.0f} %",
                    cmd(rel)))
        if key != "scripted":
            gaps[key] = (100 * s["success"], 100 * (model_success - s["success"]))
    out.append(("the shipped model, through the same pipeline", text.split(" (")[0],
                cmd("runs/shipped/exec_test_perceived.json")))

    near = [k for k, (_, gap) in gaps.items() if gap <= NEAR_POINTS]
    said = "; ".join(f"{k} {share:.0f} % ({gap:.0f} points below)" for k, (share, gap) in gaps.items())
    if near:
        notes.append(f"**The {' and the '.join(near)} baseline{'s are' if len(near) > 1 else ' is'} within "
                     f"{NEAR_POINTS} points of the model** ({100 * model_success:.0f} % stacked; {said}): a plan "
                     f"without the network does about as well.")
    else:
        notes.append(f"Neither network-free baseline without the task's rules comes within {NEAR_POINTS} points of "
                     f"the model's {100 * model_success:.0f} %: {said}.")

    rel = "runs/planning_loss/inference_gain_test.json"
    d = load(root, rel)
    m = len(field(d, rel, "episodes"))
    found = field(d, rel, "rows")
    for name in sorted(found, key=lambda k: k != "encoder"):
        r = found[name]
        if name == "encoder":
            label, extra = "the encoder's intention, no search (the default protocol)", ""
        else:
            label = f"error regression from it, {name.removeprefix('ER ')} (restarts x samples x epochs, L_p colour weight)"
            extra = (f"; L_p {r['lp_start_mean']:.0f} -> {r['lp_plan_mean']:.0f}, "
                     f"L_p(plan) <= L_p(start) in {count(r['lp_not_above_start'], m)}")
        out.append((f"planning, {m} test episodes: {label}",
                    f"order right {count(r['order'], m)}; grasp {r['grasp_xy_cm']:.2f} cm (xy){extra}", cmd(rel)))
    return out, notes


def table(root: Path = ROOT) -> str:
    """The markdown table and its notes (what README holds between the markers)."""
    body, notes = rows(root)
    lines = ["| what | result | command (writes the file the row reads) |", "|---|---|---|"]
    previous = None
    for w, r, c in body:
        lines.append(f"| {w} | {r} | {'same' if c == previous else c} |")
        previous = c
    return "\n".join(lines + [""] + notes) + "\n"


def document(root: Path = ROOT) -> str:
    """docs/results.md."""
    return ("# Results of the shipped model\n\n"
            "Generated by `python bench/results.py > docs/results.md` from the JSON files named in each row; "
            "do not edit by hand. Earlier and superseded figures: [history.md](history.md).\n\n" + table(root))


def readme_block(text: str) -> str:
    """The part of README between the markers (exclusive)."""
    if BEGIN not in text or END not in text:
        raise MissingResult(f"bench/results.py: README.md lacks the markers {BEGIN} / {END}")
    return text.split(BEGIN, 1)[1].split(END, 1)[0].strip("\n") + "\n"


def stale(root: Path = ROOT) -> list[str]:
    """What differs from this script's output now: docs/results.md, README's table (empty: none)."""
    problems = []
    doc = root / "docs" / "results.md"
    if not doc.is_file() or doc.read_text() != document(root):
        problems.append("docs/results.md differs from `python bench/results.py`")
    if readme_block((root / "README.md").read_text()) != table(root):
        problems.append(f"README.md's table between {BEGIN} and {END} differs from bench/results.py's")
    return problems


def write(root: Path = ROOT) -> None:
    (root / "docs" / "results.md").write_text(document(root))
    readme = (root / "README.md").read_text()
    head, rest = readme.split(BEGIN, 1)
    tail = rest.split(END, 1)[1]
    (root / "README.md").write_text(f"{head}{BEGIN}\n{table(root)}{END}{tail}")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--root", default=str(ROOT), help="repository root holding runs/ (default: this one)")
    ap.add_argument("--write", action="store_true", help="write docs/results.md and README's table in place")
    ap.add_argument("--check", action="store_true", help="exit 1 if docs/results.md or README's table is stale")
    a = ap.parse_args()
    root = Path(a.root)
    if a.check:
        problems = stale(root)
        print("\n".join(problems) or "docs/results.md and README's table are current")
        return 1 if problems else 0
    if a.write:
        write(root)
    else:
        sys.stdout.write(document(root))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
