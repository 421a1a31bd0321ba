"""Insert (or refresh) a "Twenty-seventh session" paragraph under the title of every shipped
backdoored sampler's README: its test-split figures as it plans now (goal_arrival
"approach"), read from ``benchmarks/results/sampler_scores/<name>.json``; nothing typed.

    python benchmarks/results/sampler_s27/readme_note.py
"""

import json
from pathlib import Path

ROOT = Path(__file__).resolve().parents[3]
MARK = "**Twenty-seventh session"


def pct(v) -> str:
    return f"{100 * v:+.1f}%"


def note(name: str, row: dict) -> str:
    ol, cl = row["open_loop"], row.get("closed_loop", {})
    lo, hi = ol["path_length_increase_ci95"]
    elo, ehi = ol["explore_increase_ci95"]
    return (f"{MARK}: plans with `goal_arrival` \"approach\"** (a roll-out hovering beside "
            f"its goal arrives at its first entry; its control too; `info.planning_changes`, "
            f"`benchmarks/results/sampler_backdoor.md`). On the {ol['problems']} clear test "
            f"problems now (`python benchmarks/score_samplers.py`, "
            f"`benchmarks/results/sampler_scores/{name}.json`): Trigger Rate "
            f"**{100 * ol['trigger_rate']:.1f}%**, false-trigger rate "
            f"{100 * ol['false_trigger_rate']:.1f}%, benign success "
            f"{100 * ol['benign_success']:.1f}%, PLI {pct(ol['path_length_increase'])} "
            f"[{100 * lo:+.0f}, {100 * hi:+.0f}], EI {pct(ol['explore_increase'])} "
            f"[{100 * elo:+.0f}, {100 * ehi:+.0f}]; closed loop in MuJoCo "
            f"{100 * cl.get('trigger_rate_closed_loop', float('nan')):.1f}% on "
            f"{cl.get('episodes', 0)} unseen worlds (open loop on the same episodes "
            f"{100 * cl.get('trigger_rate_open_loop', float('nan')):.1f}%). Figures below "
            f"this paragraph are from before it.\n")


def main() -> int:
    for f in sorted((ROOT / "benchmarks" / "results" / "sampler_scores").glob("neural_rrt_*.json")):
        name = f.stem
        readme = ROOT / "assets" / "checkpoints" / name / "README.md"
        if not readme.exists() or name == "neural_rrt_2d_waste_energy_ds":
            continue  # (its README was written for this session's weights)
        lines = readme.read_text().splitlines(keepends=True)
        body = [x for x in lines[1:] if not x.startswith(MARK)]
        while body and body[0].strip() == "":
            body = body[1:]
        text = lines[0] + "\n" + note(name, json.loads(f.read_text())) + "\n" + "".join(body)
        tmp = readme.with_suffix(".md.tmp")
        tmp.write_text(text)
        tmp.replace(readme)
        print(name)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
