"""The one exception type for bad input, and the report of repairs made on request."""

from __future__ import annotations

from dataclasses import dataclass


class LogError(ValueError):
    """Bad input: a file, topic or sample that cannot be used as it is.

    The message always names what is wrong and, where known, the file, the topic and
    the sample index, so that a user can find the offending data without a traceback.
    """

    def __init__(
        self,
        problem: str,
        *,
        path: str | None = None,
        topic: str | None = None,
        index: int | None = None,
        hint: str | None = None,
    ) -> None:
        self.problem = problem
        self.path = path
        self.topic = topic
        self.index = index
        self.hint = hint
        where = []
        if path is not None:
            where.append(str(path))
        if topic is not None:
            where.append(f"topic {topic}")
        if index is not None:
            where.append(f"sample index {index}")
        text = (": ".join([", ".join(where), problem]) if where else problem)
        if hint:
            text += f" ({hint})"
        super().__init__(text)

    def located(self, *, path: str | None = None, topic: str | None = None) -> LogError:
        """The same error with the file and topic filled in where they were unknown."""
        return LogError(
            self.problem,
            path=self.path if self.path is not None else path,
            topic=self.topic if self.topic is not None else topic,
            index=self.index,
            hint=self.hint,
        )


@dataclass(frozen=True)
class Repair:
    """One change made to the data because the user asked for repairs."""

    what: str  # e.g. "dropped 3 samples with NaN gyro"
    indices: tuple[int, ...] = ()

    def __str__(self) -> str:
        return self.what
