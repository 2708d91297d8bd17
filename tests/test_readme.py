"""The README's examples run as written: its Python runs; each of its ``python -m ia_bench``
commands composes and passes every config check (``stages.plan``, which does no work); each
report and benchmark command is accepted by its parser; each sweep it names exists (the sweeps
themselves launch in test_sweeps.py)."""

from __future__ import annotations

import re
import shlex

import pytest
import torch
from hydra import compose, initialize_config_dir
from test_app import ROOT

from ia_bench.bench.__main__ import parser as bench_parser
from ia_bench.config import conf_dir
from ia_bench.pipeline import stages
from ia_bench.report.__main__ import parser as report_parser

README = (ROOT / "README.md").read_text()


def blocks(language: str) -> list[str]:
    return re.findall(rf"```{language}\n(.*?)```", README, flags=re.DOTALL)


def commands(prefix: str) -> list[list[str]]:
    """The README's shell commands that start with ``prefix`` (continuations joined, comments dropped)."""
    found = []
    for raw in "\n".join(blocks("bash")).replace("\\\n", " ").splitlines():
        line = raw.split("  #")[0].strip()
        if line.startswith(prefix + " ") or line == prefix:
            found.append(shlex.split(line)[len(prefix.split()) :])
    assert found, f"no {prefix!r} command in the README"
    return found


def first_of_each_sweep(override: str) -> str:
    """``key=a,b,c`` -> ``key=a`` (Hydra's sweep syntax), lists in brackets left whole."""
    key, _, value = override.partition("=")
    return override if value.startswith("[") or "," not in value else f"{key}={value.split(',')[0]}"


def test_the_readmes_python_runs(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    for code in blocks("python"):
        exec(compile(code, "README.md", "exec"), {})


@pytest.mark.parametrize("args", commands("python -m ia_bench"), ids=" ".join)
def test_each_app_command_composes_and_passes_the_config_checks(args):
    if "--config-name" in args:
        sweep = args[args.index("--config-name") + 1]
        assert (ROOT / "sweeps" / f"{sweep}.yaml").is_file()
        return
    overrides = [first_of_each_sweep(a) for a in args if a != "-m" and not a.startswith("hydra")]
    if any("<" in a for a in overrides) or ("pretrain.device=cuda" in overrides and not torch.cuda.is_available()):
        pytest.skip("a placeholder, or a GPU this machine lacks")
    with initialize_config_dir(config_dir=str(conf_dir()), version_base="1.3"):
        stages.plan(compose("config", overrides=overrides))


@pytest.mark.parametrize("args", commands("python -m ia_bench.report"), ids=" ".join)
def test_each_report_command_parses(args):
    report_parser().parse_args(args)


@pytest.mark.parametrize("args", commands("python -m ia_bench.bench"), ids=" ".join)
def test_each_benchmark_command_parses(args):
    bench_parser().parse_args(args)
