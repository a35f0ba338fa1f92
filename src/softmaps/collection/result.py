"""What a collection run did: :class:`CollectionResult`."""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

__all__ = ["CollectionResult"]

#: Pairs listed by name in a summary; the others are counted.
_LISTED = 20


@dataclass(frozen=True)
class CollectionResult:
    """Outcome of :func:`~softmaps.collection.compute_collection`.

    Attributes
    ----------
    store : Path
    shapes : list of str
        Shapes preprocessed or found cached.
    failed_shapes : dict of str to str
        Why each failed shape failed.
    pairs : list of (str, str)
        Every requested pair ``(source, target)``.
    computed, reused : list of (str, str)
        Pairs computed by this run, and pairs found current in the store (or finished by a
        concurrent run).
    failed_pairs, skipped_pairs : dict of (str, str) to str
        Pairs whose solve failed, and pairs left out because one of their shapes failed.
    elapsed : float
        Seconds of the whole run.
    timings : dict of str to float
        ``"preprocess"`` and ``"solve"``: summed task seconds (on the workers) of this run;
        ``"startup"``: cluster start or connection.
    bases : Path or None
        ``bases.npz`` when collection bases were computed.
    cluster : str
        Where the work ran (``"none needed"`` when nothing was to compute,
        ``"none (dry run)"`` for a dry run).
    pending : list of (str, str)
        Pairs that were missing or stale when the run began (what a dry run would compute).
    notes : list of str
        Files of the store found unusable (damaged, foreign, inconsistent, links) and what
        was done about them (recomputed, rebuilt, rewritten), one line each.
    """

    store: Path
    shapes: list = field(default_factory=list)
    failed_shapes: dict = field(default_factory=dict)
    pairs: list = field(default_factory=list)
    computed: list = field(default_factory=list)
    reused: list = field(default_factory=list)
    failed_pairs: dict = field(default_factory=dict)
    skipped_pairs: dict = field(default_factory=dict)
    elapsed: float = 0.0
    timings: dict = field(default_factory=dict)
    bases: Path | None = None
    cluster: str = ""
    pending: list = field(default_factory=list)
    notes: list = field(default_factory=list)

    @property
    def complete(self) -> bool:
        """Every requested pair has a current map in the store."""
        return len(self.computed) + len(self.reused) == len(self.pairs)

    @property
    def dry_run(self) -> bool:
        """The run only planned (nothing was computed or written)."""
        return self.cluster.startswith("none (dry run)")

    def summary(self) -> str:
        """A few lines for people: counts, time, failures.

        Returns
        -------
        str
        """
        return self._plan_summary() if self.dry_run else self._run_summary()

    def _plan_summary(self) -> str:
        lines = [f"store       {self.store}",
                 f"shapes      {len(self.shapes)} readable, {len(self.failed_shapes)} not",
                 f"pairs       {len(self.pairs)} requested: {len(self.reused)} current, "
                 f"{len(self.pending)} to compute, {len(self.skipped_pairs)} skipped"]
        lines += [f"to compute  {s} -> {t}" for s, t in self.pending[:_LISTED]]
        if len(self.pending) > _LISTED:
            lines.append(f"            ... and {len(self.pending) - _LISTED} more")
        return "\n".join(lines + self._note_lines())

    def _note_lines(self) -> list[str]:
        lines = [f"note        {n}" for n in self.notes[:_LISTED]]
        if len(self.notes) > _LISTED:
            lines.append(f"            ... and {len(self.notes) - _LISTED} more notes")
        return lines

    def _run_summary(self) -> str:
        rate = len(self.computed) / self.elapsed * 60 if self.elapsed > 0 else 0.0
        t = self.timings
        lines = [
            f"store       {self.store}",
            f"cluster     {self.cluster}",
            f"shapes      {len(self.shapes)} ok, {len(self.failed_shapes)} failed",
            f"pairs       {len(self.pairs)} requested: {len(self.computed)} computed, "
            f"{len(self.reused)} already current, {len(self.failed_pairs)} failed, "
            f"{len(self.skipped_pairs)} skipped",
            f"time        {self.elapsed:.1f} s ({rate:.1f} pairs/min computed): cluster start "
            f"{t.get('startup', 0):.1f} s; summed task time: preprocessing "
            f"{t.get('preprocess', 0):.1f} s, pairs {t.get('solve', 0):.1f} s",
        ]
        lines += [f"failed      shape {n}: {msg}" for n, msg in self.failed_shapes.items()]
        lines += [f"failed      pair {s} -> {t}: {msg}"
                  for (s, t), msg in list(self.failed_pairs.items())[:10]]
        if self.bases is not None:
            lines.append(f"bases       {self.bases}")
        return "\n".join(lines + self._note_lines())
