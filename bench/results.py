"""The results table of the shipped model, generated from the JSON files its evaluations wrote.

Each row reads one file and names the command that wrote it, so the table says no more than
was measured, and a rerun of that command changes the table on the next run of this script:

- ``runs/shipped/test_probe.json``: the planning probe on the test split (``vpc-stack probe``);
- ``runs/shipped/exec_test_perceived.json``: executed success, grounded and fair-raw, with the
  kinematics seeing only the blocks localised in the first frame (``vpc-stack eval --execute``);
- ``runs/shipped/exec_test.json``: the same evaluation before perception-only kinematics (old);
- ``runs/baselines_test.json``: plans without a network through the same pipeline
  (``bench/baselines.py``);
- ``runs/planning_loss/inference_gain_test.json``: the encoder's intention against error
  regression from it (``bench/inference_gain.py``);
- ``runs/planning_loss/shipped_val.json``: does the planning loss rank plans by their grasp
  error near the encoder's intention (``bench/planning_loss.py``, validation split)?

    python bench/results.py > docs/results.md     # what docs/results.md holds
    python bench/results.py --write               # writes docs/results.md and README's table
    python bench/results.py --check               # exit 1 if either is stale

The README holds the table between ``<!-- results:begin -->`` and ``<!-- results:end -->``;
``tests/test_results_table.py`` fails when README or docs/results.md differ from this script's
output. If a baseline without the network comes within ``NEAR_POINTS`` of the model's executed
success, the sentence under the table says so in bold. Standard library only.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent
BEGIN, END = "<!-- results:begin -->", "<!-- results:end -->"
NEAR_POINTS = 20  # a baseline this close to the model (percentage points) is said so in words

_EVAL = ("vpc-stack eval --run runs/shipped --data data/test.h5 --json {} --execute --ground both "
         "--batch-episodes 45 --threads 2 --no-progress")
# Each file the table reads and the command that writes it (docs/, runs/shipped/TRAINING.md).
COMMANDS = {
    "runs/shipped/test_probe.json":
        "vpc-stack probe --run runs/shipped --train data/train.h5 --val data/test.h5 "
        "--episodes 50 --threads 2 --json runs/shipped/test_probe.json",
    "runs/shipped/exec_test_perceived.json": _EVAL.format("runs/shipped/exec_test_perceived.json"),
    "runs/shipped/exec_test.json": _EVAL.format("runs/shipped/exec_test.json"),
    "runs/baselines_test.json":
        "python bench/baselines.py --train data/train.h5 --data data/test.h5 --episodes 45 "
        "--radii 1 2 3 4 5 --json runs/baselines_test.json --plot docs/executed_radius.png",
    "runs/planning_loss/shipped_val.json":
        "python bench/planning_loss.py runs/shipped --data data/val.h5 --episodes 30 "
        "--json runs/planning_loss/shipped_val.json",
    "runs/planning_loss/shipped_perm_val.json":
        "python bench/planning_loss.py runs/shipped --data data/val.h5 --episodes 45 --perm --threads 1 "
        "--json runs/planning_loss/shipped_perm_val.json",
    "runs/planning_loss/inference_gain_test.json":
        "python bench/inference_gain.py runs/shipped --data data/test.h5 --episodes 45 "
        "--protocol 1x8x10 --colour-weights 20 --json runs/planning_loss/inference_gain_test.json",
}
# Files of a superseded measurement: the code that wrote them (older than today's).
OLD = {"runs/shipped/exec_test.json": "with the code before 7575edf"}
BASELINES = {
    "mean": "baseline: the mean demonstration trajectory",
    "nearest": "baseline: the nearest training episode by the goal image",
    "scripted": "baseline: scripted planner (colour perception + the expert; knows the task's "
                "rules)",
}

Row = tuple[str, str, str]  # what, result, command


class MissingResult(SystemExit):
    """A file the table needs is absent or lacks a field: the message names it and its command."""


class Result:
    """One JSON file the table reads; ``get(*keys)`` raises :class:`MissingResult` naming it."""

    def __init__(self, root: Path, rel: str, data: Any = None, keys: tuple = ()):
        self.rel, self.keys = rel, keys
        if data is None:
            path = root / rel
            if not path.is_file():
                raise MissingResult(f"bench/results.py: {rel} is missing; it is written by: "
                                    f"{COMMANDS[rel]}")
            data = json.loads(path.read_text())
        self.data = data

    def get(self, *keys: Any) -> Any:
        d = self.data
        for k in keys:
            try:
                d = d[k]
            except (KeyError, IndexError, TypeError):
                where = "/".join(map(str, self.keys + keys))
                raise MissingResult(f"bench/results.py: {self.rel} has no {where}; rerun: "
                                    f"{COMMANDS[self.rel]}") from None
        return d

    def at(self, *keys: Any) -> Result:
        return Result(Path(), self.rel, self.get(*keys), self.keys + keys)

    def executed(self, ground: bool) -> Result:
        """The ``executed`` entry of an ``eval --execute`` file with this grounding switch."""
        for i, e in enumerate(self.get("executed")):
            if isinstance(e, dict) and e.get("ground") is ground:
                return self.at("executed", i)
        raise MissingResult(f"bench/results.py: {self.rel} has no executed entry with "
                            f"ground={ground}; rerun: {COMMANDS[self.rel]}")

    def command(self) -> str:
        return f"`{COMMANDS[self.rel]}`" + (f" {OLD[self.rel]}" if self.rel in OLD else "")


def count(share: float, n: int) -> str:
    return f"{round(share * n)}/{n}"


def stacked(e: Result) -> str:
    """``a/n stacked (seen b/m, unseen c/k)`` of one ``executed`` entry."""
    a, s, u = (e.at(k) for k in ("all", "seen", "unseen"))
    return (f"{count(a.get('success'), a.get('n'))} stacked "
            f"(seen {count(s.get('success'), s.get('n'))}, "
            f"unseen {count(u.get('success'), u.get('n'))})")


def probe_rows(root: Path) -> list[Row]:
    p = Result(root, "runs/shipped/test_probe.json")
    n, ns, nu = (p.get(f"val_start_n{k}") for k in ("", "_seen", "_unseen"))
    return [(f"plans from 5 observed frames + the goal image, {n} test episodes "
             "(default protocol: the encoder's intention)",
             f"order right seen {count(p.get('val_start_order_seen'), ns)}, unseen "
             f"{count(p.get('val_start_order_unseen'), nu)}; grasp "
             f"{p.get('val_start_grasp_xy_cm'):.2f} cm (xy) / "
             f"{p.get('val_start_grasp_z_cm'):.2f} cm (z); "
             f"encoder swap follows the layout {100 * p.get('swap_encoder_follows'):.0f} %; "
             f"colours kept {p.get('val_start_colour_kept'):.2f}", p.command())]


def executed_rows(root: Path) -> tuple[list[Row], float]:
    """The executed rows, and the model's grounded success share (for the baselines)."""
    d = Result(root, "runs/shipped/exec_test_perceived.json")
    grounded, raw = d.executed(True), d.executed(False).at("all")
    g = grounded.at("all")
    n = raw.get("n")
    out = [("executed, grounded, perception only before execution (45 test episodes)",
            stacked(grounded), d.command()),
           ("executed, raw plans under the grounded plans' kinematics rules (fair raw), "
            "perception only",
            f"{count(raw.get('success'), n)} stacked; {count(raw.get('executed'), n)} executed, "
            f"{n - round(raw.get('executed') * n)} refused by the kinematic check", d.command()),
           (f"attention-window centre to the projected TCP, mean over the {g.get('n')} test plans "
            "(the paper: it tracks the hand)",
            f"{g.get('attention_mean_px'):.1f} px; a window fixed at the image centre "
            f"{g.get('centre_baseline_mean_px'):.1f} px", d.command())]
    old = Result(root, "runs/shipped/exec_test.json")
    og, orw = old.executed(True).at("all"), old.executed(False).at("all")
    out.append(("old: the same, with the true block poses in the kinematics and raw under the "
                "default rules",
                f"grounded {count(og.get('success'), og.get('n'))}; raw "
                f"{count(orw.get('success'), orw.get('n'))} stacked, "
                f"{count(orw.get('executed'), orw.get('n'))} executed", old.command()))
    return out, g.get("success")


def baseline_rows(root: Path, model: float) -> tuple[list[Row], str]:
    """The baselines' rows and the sentence on how near the network-free ones come to the model."""
    b = Result(root, "runs/baselines_test.json")
    out, gaps = [], {}
    for key, what in BASELINES.items():
        s = b.at("summary", key)
        out.append((what, f"{count(s.get('success'), s.get('n'))} stacked; goal order right "
                          f"{100 * s.get('order_right'):.0f} %", b.command()))
        if key != "scripted":
            gaps[key] = (100 * s.get("success"), 100 * (model - s.get("success")))
    d = Result(root, "runs/shipped/exec_test_perceived.json")
    out.append(("the shipped model, through the same pipeline",
                stacked(d.executed(True)).split(" (")[0], d.command()))
    sweep = {k: b.at("summary", k).get("success_by_radius") for k in ("mean", "nearest", "model")}
    radii = list(sweep["model"])
    out.append((f"executed success against the wrong-plan radius ({', '.join(radii)} cm; a plan with a "
                "contact farther from every cube is executed as planned)",
                "; ".join(f"{k} " + " / ".join(f"{100 * v[r]:.0f}" for r in radii) + " %"
                          for k, v in sweep.items()), b.command()))
    near = [k for k, (_, gap) in gaps.items() if gap <= NEAR_POINTS]
    said = "; ".join(f"{k} {share:.0f} % ({gap:.0f} points below)"
                     for k, (share, gap) in gaps.items())
    if near:
        are = "baselines are" if len(near) > 1 else "baseline is"
        return out, (f"**The {' and the '.join(near)} {are} within {NEAR_POINTS} points of the "
                     f"model** ({100 * model:.0f} % stacked; {said}): a plan without the network "
                     "does about as well.")
    return out, (f"Neither network-free baseline without the task's rules comes within "
                 f"{NEAR_POINTS} points of the model's {100 * model:.0f} %: {said}.")


def planning_rows(root: Path) -> list[Row]:
    d = Result(root, "runs/planning_loss/inference_gain_test.json")
    m = len(d.get("episodes"))
    found = d.get("rows")
    out = []
    for name in sorted(found, key=lambda k: k != "encoder"):
        r = d.at("rows", name)
        if name == "encoder":
            label, extra = "the encoder's intention, no search (the default protocol)", ""
        else:
            label = (f"error regression from it, {name.removeprefix('ER ')} "
                     "(restarts x samples x epochs, L_p colour weight)")
            extra = (f"; L_p {r.get('lp_start_mean'):.0f} -> {r.get('lp_plan_mean'):.0f}, "
                     f"L_p(plan) <= L_p(start) in {count(r.get('lp_not_above_start'), m)}")
        out.append((f"planning, {m} test episodes: {label}",
                    f"order right {count(r.get('order'), m)}; grasp {r.get('grasp_xy_cm'):.2f} cm "
                    f"(xy){extra}", d.command()))
    return out


def loss_rows(root: Path) -> list[Row]:
    d = Result(root, "runs/planning_loss/shipped_val.json")
    t = d.at("table")
    paper, colour = (t.at("candidates", k) for k in ("today (paper L_p)", "colour 20"))
    n, per = len(d.get("episodes")), d.get("intentions_per_episode")
    return [(f"does the planning loss rank plans? {n} validation episodes x {per} intentions: "
             "Spearman rho with the grasp error near the encoder (> 0: a lower loss, a better plan)",
             f"paper's L_p {paper.get('grasp_xy_cm local'):.2f}; colour-weighted L_p (the default) "
             f"{colour.get('grasp_xy_cm local'):.2f}; the imagined last frame shows the tower the "
             f"motion builds in {100 * t.get('coupling', 'imagined_equals_motor'):.0f} %",
             d.command()),
            role_row(root)]


def role_row(root: Path) -> Row:
    """Can the goal image choose the roles? The default L_p on the shipped model's intention
    against its role orders (``bench/planning_loss.py --perm``)."""
    d = Result(root, "runs/planning_loss/shipped_perm_val.json")
    seen, unseen = (d.at("representability", g) for g in ("seen", "unseen"))
    c = [g.at("candidates", "colour 20") for g in (seen, unseen)]
    return ("can the goal image choose the roles? the colour-weighted L_p (the default) on the intention's places "
            f"given to the roles in all 6 orders, {seen.get('episodes')} + {unseen.get('episodes')} validation "
            "episodes of the seen + unseen orders",
            f"the tower's place (base) chosen right {100 * c[0].get('beats_other_bases'):.0f} / "
            f"{100 * c[1].get('beats_other_bases'):.0f} %; the middle and top (only the imagined colours tell) "
            f"{100 * c[0].get('beats_swap'):.0f} / {100 * c[1].get('beats_swap'):.0f} %",
            d.command())


def table(root: Path = ROOT) -> str:
    """The markdown table and the sentence under it (what README holds between the markers)."""
    executed, model = executed_rows(root)
    baselines, said = baseline_rows(root, model)
    lines = ["| what | result | command (writes the file the row reads) |", "|---|---|---|"]
    previous = None
    every = probe_rows(root) + executed + baselines + planning_rows(root) + loss_rows(root)
    for what, result, command in every:
        lines.append(f"| {what} | {result} | {'same' if command == previous else command} |")
        previous = command
    return "\n".join(lines + ["", said]) + "\n"


def document(root: Path = ROOT) -> str:
    """docs/results.md."""
    return ("# Results of the shipped model\n\n"
            "Generated by `python bench/results.py > docs/results.md` from the JSON files named in "
            "each row; do not edit by hand. Earlier and superseded figures: "
            "[history.md](history.md).\n\n" + table(root))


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
        problems.append(f"README.md's table between {BEGIN} and {END} differs from "
                        "bench/results.py's")
    return problems


def write(root: Path = ROOT) -> None:
    """Write docs/results.md and README's table in place."""
    (root / "docs" / "results.md").write_text(document(root))
    readme = (root / "README.md").read_text()
    readme_block(readme)  # the markers are there
    head, rest = readme.split(BEGIN, 1)
    tail = rest.split(END, 1)[1]
    (root / "README.md").write_text(f"{head}{BEGIN}\n{table(root)}{END}{tail}")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--root", default=str(ROOT),
                    help="repository root holding runs/ (default: this one)")
    ap.add_argument("--write", action="store_true", help="write docs/results.md and README's table")
    ap.add_argument("--check", action="store_true", help="exit 1 if either of them is stale")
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
