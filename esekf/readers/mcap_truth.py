"""Ground truth in an MCAP file: which topic (named, or a plausible reference) and its samples.

The choice itself is :mod:`esekf.readers.reference`'s; this module gives it what it looks
at (topic names, message types, the frame ids of each candidate's first message) and turns
the chosen topic's messages into :class:`esekf.log.GroundTruth`, or into a notice when an
automatically chosen topic's content is in doubt.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from esekf.errors import LogError, Repair
from esekf.log import GroundTruth
from esekf.readers.cdr_imu import decode_fixed, flatten_ros1, flatten_ros2
from esekf.readers.mcap_records import McapFile
from esekf.readers.mcap_topics import TopicChoice, TopicInfo
from esekf.readers.reference import Candidate, TruthPick, chosen_truth, ground_truth, not_used, pick_truth

__all__ = ["TruthOutcome", "choose_truth", "first_frames", "read_truth"]

_FRAME_PATHS = ("header.frame_id", "child_frame_id")


def first_frames(mf: McapFile, info: TopicInfo) -> tuple[str, ...]:
    """Header and child frame ids of the topic's first message; () when they cannot be read."""
    ch = mf.channels[info.channel_ids[0]]
    schema = mf.schemas.get(ch.schema_id)
    if schema is None or info.family not in ("ros2", "ros1"):
        return ()
    text = schema.data.decode("utf-8", errors="replace")
    flatten = flatten_ros2 if info.family == "ros2" else flatten_ros1
    layout = flatten(schema.name, text)
    if layout is None:
        return ()
    codes = dict(layout.fields)
    paths = [p for p in _FRAME_PATHS if codes.get(p) == "str"]
    if not paths:
        return ()
    try:
        data = mf.first_message(info.channel_ids[0])
    except LogError:
        return ()
    if data is None:
        return ()
    res = decode_fixed(data, np.zeros(1, np.int64), np.array([len(data)]), layout, paths)
    if not res.ok.all():
        return ()
    return tuple(s for p in paths for s in res.strings[p][0][:1] if s)


def choose_truth(mf: McapFile, choice: TopicChoice) -> tuple[TopicInfo | None, TruthPick | None]:
    """The ground-truth topic to read: the named one, else the one plausible reference.

    The pick is None when the topic was named (or ``""``: none).
    """
    if choice.truth is not None or not choice.truth_candidates:
        return choice.truth, None
    infos = list(choice.truth_candidates)
    cands = [Candidate(t.topic, t.schema_name, t.count, first_frames(mf, t)) for t in infos]
    pick = pick_truth(cands)
    chosen = infos[cands.index(pick.chosen)] if pick.chosen is not None else None
    return chosen, pick


@dataclass(frozen=True)
class TruthOutcome:
    """Ground truth read (or not), and what to say about it."""

    truth: GroundTruth | None
    topic: TopicInfo | None  # the topic it came from
    why: str | None  # for the provenance: why this topic, or why none
    notice: str | None  # one line for the user when ground truth was left out
    data: Any = None  # the topic's decoded messages, when they were read (for the counts)


def read_truth(
    mf: McapFile,
    choice: TopicChoice,
    read: Callable[[McapFile, TopicInfo, str], Any],
    times: Callable[[Any], np.ndarray],
    t_imu: np.ndarray,
    repair: bool,
    repairs: list[Repair],
    src: str,
    *,
    chosen: tuple[TopicInfo | None, TruthPick | None] | None = None,
) -> TruthOutcome:
    """The ground truth of the file: the named topic (whose problems are errors, or repairs
    on request) or the one plausible reference, which any doubt leaves out with a notice.

    ``read`` decodes a topic's messages, ``times`` gives their stamps (header or log time);
    ``chosen``: what :func:`choose_truth` gave, where the caller has asked it already.
    """
    info, pick = chosen if chosen is not None else choose_truth(mf, choice)
    if info is None:
        return TruthOutcome(None, None, pick.why if pick else None, pick.notice if pick else None)
    if pick is None:
        data = read(mf, info, src)
        if not len(data):
            return TruthOutcome(None, None, None, None)
        # Taken out of the decoded columns: only the reordered copy stays alive.
        q = data.columns.pop("q_xyzw")[:, [3, 0, 1, 2]]
        gt = ground_truth(times(data), q, _frame(data), repair, repairs, src, info.topic)
        return TruthOutcome(gt, info, None, None, data)
    try:
        data = read(mf, info, src)
        t = times(data)
        q = data.columns.pop("q_xyzw")[:, [3, 0, 1, 2]]
        gt = chosen_truth(t, q, _frame(data), t_imu, repair, repairs, src, info.topic)
        return TruthOutcome(gt, info, pick.why, None, data)
    except LogError as e:  # ground truth is optional: a broken candidate is let go
        doubt = e.problem
    why = f"{info.topic} ({info.schema_name}): {doubt}"
    return TruthOutcome(None, None, why, not_used([info.topic], why))


def _frame(data) -> str:
    return data.frame_ids[0] if data.frame_ids else "reference"
