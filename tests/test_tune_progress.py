"""tune's progress bar says which study it is drawing: each cross-validation fold, then the
final study, each from 0 % to 100 %."""

from __future__ import annotations

import io
import re
import sys

from cli_logs import motion, write_csv

from esekf.cli import main


class FakeTerminal(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_each_study_has_its_own_labelled_bar(tmp_path, monkeypatch, capsys):
    logs = [write_csv(tmp_path / f"log{k}.csv", motion(n=400, seed=k)) for k in (1, 2)]
    term = FakeTerminal()
    monkeypatch.setattr(sys, "stderr", term)
    args = ["tune", *map(str, logs), "--folds", "2", "--trials", "4", "--batch", "2", "--params", "acc_noise"]
    assert main(args) == 0
    assert "fold 2:" in capsys.readouterr().out
    # every drawing of the bar: its label and how far it is
    draws = re.findall(r"\r(tune [^\[]*?)\s*\[[#-]+\]\s+([\d.]+)%", term.getvalue())
    labels = list(dict.fromkeys(label for label, _ in draws))
    assert labels == ["tune fold 1/2", "tune fold 2/2", "tune final study"], draws
    for label in labels:
        assert [p for lab, p in draws if lab == label][-1] == "100.0", (label, draws)
    # each bar counts its own study (2 of 4 trials after the first batch), not where the
    # previous one ended
    assert [next(p for lab, p in draws if lab == label) for label in labels] == ["50.0"] * 3, draws
