"""The README's "Using it" block is tested as written: every ``npb`` command in it parses with
the real command line (no flag or subcommand has drifted), and the cheap ones run, in
order, at tiny sizes."""

import re
import shlex
from pathlib import Path

import pytest

from sim.cli.main import build_parser, main

README = Path(__file__).resolve().parents[2] / "README.md"


def using_it_commands() -> list[list[str]]:
    """The ``npb`` commands of the first bash block under "## Using it", as argv lists."""
    text = README.read_text()
    section = text[text.index("## Using it"):]
    block = section[section.index("```bash") + len("```bash"):]
    block = block[: block.index("```")]
    joined = re.sub(r"\\\n\s*", " ", block)  # continuation lines
    cmds = []
    for line in joined.splitlines():
        line = line.split("#", 1)[0].strip()
        if line.startswith("npb "):
            argv = shlex.split(line)[1:]
            # a placeholder list of checkpoints stands for one real one
            argv = ["assets/checkpoints/neural_rrt_2d" if a == "CKPT" else a for a in argv
                    if a not in ("[CKPT", "...]")]
            cmds.append(argv)
    return cmds


def test_the_using_it_block_lists_the_main_commands():
    names = {c[0] for c in using_it_commands()}
    assert {"dataset", "train", "inject", "backdoor-eval", "demo", "defend", "tables"} <= names


@pytest.mark.parametrize("argv", using_it_commands(), ids=lambda a: " ".join(a[:2]))
def test_every_using_it_command_parses_as_written(argv, capsys):
    if "--help" in argv:
        with pytest.raises(SystemExit) as e:
            build_parser().parse_args(argv)
        assert e.value.code == 0 and "usage: npb" in capsys.readouterr().out
        return
    args = build_parser().parse_args(argv)
    assert callable(args.func)


def test_the_first_using_it_commands_run_in_order_at_tiny_sizes(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    tiny = {"--maps": "20", "--paths-per-map": "2", "--workers": "1"}
    ran = []
    for argv in using_it_commands():
        if argv[:2] == ["dataset", "generate"]:
            argv = [tiny.get(prev, a) if prev in tiny else a
                    for prev, a in zip(["", *argv[:-1]], argv, strict=True)]
        if argv[0] in ("maps", "behaviors") or argv[:1] == ["dataset"]:
            assert main(argv) == 0, argv
            ran.append(" ".join(argv[:2]))
        if argv[:2] == ["dataset", "preview"]:
            break
    assert ran[:1] == ["maps --out"] and "dataset preview" in ran
    assert (tmp_path / "maps.png").is_file() and (tmp_path / "preview.png").is_file()


def _flag(argv: list[str], name: str) -> str | None:
    return argv[argv.index(name) + 1] if name in argv else None


def test_every_dataset_a_using_it_command_reads_is_made_before_it():
    from backdoor.experiments.tables import PLANNER_DATA

    made: dict[str, list[str]] = {}  # dataset path -> its generate command
    for argv in using_it_commands():
        if argv[:2] == ["dataset", "generate"]:
            made[_flag(argv, "--out")] = argv
            continue
        needs = [_flag(argv, "--data")] if "--data" in argv else []
        if argv[:2] == ["dataset", "summary"] or argv[:2] == ["dataset", "preview"]:
            needs = [argv[2]]
        if "--data-root" in argv:
            needs = [f"{_flag(argv, '--data-root')}/{d}" for d in PLANNER_DATA.values()]
        for path in needs:
            assert path in made, f"`npb {' '.join(argv)}` reads {path}, which no line makes"
    assert "--world" in made["data/ds3d"] and "scene3d" in made["data/ds3d"]


def test_using_it_evaluates_the_checkpoint_it_trained():
    cmds = using_it_commands()
    out = _flag(next(c for c in cmds if c[0] == "train"), "--out")
    assert _flag(next(c for c in cmds if c[0] == "eval"), "--planner") == out
