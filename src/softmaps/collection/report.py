"""Report of a collection store: a per-pair table, validation scores, Figures 13 and 9(d).

:func:`collection_report` reads the current maps of a store (see
:func:`softmaps.collection.load_collection_maps`), and writes into an output folder:

- ``pairs.csv``: one row per map (source, target, patches, lambda*, scaled sharpness,
  sharpness relative to uniform, solver status, seconds, and with ground truth E_av / E_max
  of Eq. (5), plus the relative error of the map's projection onto the collection bases);
- ``scores_boxplot.png``: Figure 13: box plots of the validation scores (with ground truth) and
  of the scaled sharpness, for the maps and for their projections onto the first k vectors of
  the collection bases, for several k;
- ``basis_errors.png`` / ``basis_errors.csv``: Figure 9(d): relative L2 error of every map
  projected onto the first k vectors of its source and target collection bases (rows =
  sources, columns = targets; the colour scale spans 0-25 % as in the paper);
- ``summary.txt``: the table and totals as printed.

Ground truth (optional) is a folder of ``<shape>.vts`` files (one 1-based vertex id per line;
line m of two shapes' files is the same point), with optional ``<shape>.sym.vts`` giving the
left-right symmetric correspondence; E_av and E_max are the mean and max of Eq. (5) over the
direct and symmetric ground truths. Eq. (5) rewards spread maps (the uniform map scores 1), so
it is always shown beside the sharpness.
"""
from __future__ import annotations

import csv
import dataclasses
import importlib.util
import io
import os
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .._io import atomic_path
from ..errors import OutputError, ParameterError, StoreError
from ..validate import check_int
from .keys import maps_digest
from .outputs import load_bases, read_collection_maps
from .records import read_failures
from .store import OTHER_KEY, Store

__all__ = ["collection_report", "CollectionReport", "read_ground_truth", "DEFAULT_KS"]

#: Basis sizes of the projected maps in the box plots (Fig. 13).
DEFAULT_KS = (5, 10, 20)


@dataclass(frozen=True)
class CollectionReport:
    """What :func:`collection_report` computed and wrote.

    Attributes
    ----------
    rows : list of dict
        One per map: the columns of ``pairs.csv``.
    names : list of str
        The ``n`` shapes, rows (sources) and columns (targets) of ``errors``.
    errors : (n, n) float64 or None
        Relative projection errors (Fig. 9d), nan where there is no map; None without bases.
    k : int
        Basis size used for ``errors``.
    box : dict
        ``{label: {"E_av": (m,) float64, "E_s": (m,) float64}}`` per kind of map
        (``"maps"``, ``"k=5"``, ...): the data of Figure 13.
    files : list of Path
        Written files.
    notes : list of str
        Remarks: stale maps, failures, recomputed bases.
    text : str
        The printed summary (``summary.txt``).
    """

    rows: list = field(default_factory=list)
    names: list = field(default_factory=list)
    errors: np.ndarray | None = None
    k: int = 0
    box: dict = field(default_factory=dict)
    files: list = field(default_factory=list)
    notes: list = field(default_factory=list)
    text: str = ""


def read_ground_truth(gt_dir: str | os.PathLike, names) -> dict:
    """The ground-truth correspondences of the shapes that have them.

    Parameters
    ----------
    gt_dir : path-like
        Folder of ``<shape>.vts`` files (and optionally ``<shape>.sym.vts``).
    names : iterable of str
        Shapes to look for.

    Returns
    -------
    dict
        ``{name: (direct, symmetric)}``: ``(m,) int64`` 0-based file vertex ids, and the
        symmetric ones or None.
    """
    from ..evaluate import read_vts

    gt_dir = Path(gt_dir)
    out = {}
    for n in names:
        p = gt_dir / f"{n}.vts"
        if not p.is_file():
            continue
        sym = gt_dir / f"{n}.sym.vts"
        out[n] = (read_vts(p), read_vts(sym) if sym.is_file() else None)
    return out


def _gt_pairs_for(gt: dict, s: str, t: str, src_mesh, tgt_mesh) -> list:
    """Ground-truth vertex pairs ``(p, 2)`` of ``s -> t`` on the meshes: direct, symmetric."""
    from ..evaluate import gt_pairs, to_mesh_indices

    xs, _ = gt[s]
    yt, ysym = gt[t]
    if len(xs) != len(yt):
        raise ParameterError(f"ground-truth files of {s} and {t} differ in length "
                             f"({len(xs)} vs {len(yt)} lines)")
    lists = [gt_pairs(xs, yt)]
    if ysym is not None and len(ysym) == len(xs):
        lists.append(gt_pairs(xs, ysym))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # points dropped by mesh validation are left out
        lists = [to_mesh_indices(p, src_mesh, tgt_mesh) for p in lists]
    return [p for p in lists if len(p)]


def _write_text(path: Path, text: str) -> Path:
    with atomic_path(path) as tmp:
        tmp.write_text(text)
    return path


def _csv(rows) -> str:
    buf = io.StringIO()
    csv.writer(buf).writerows(rows)
    return buf.getvalue()


def _bases_for(st: Store, maps_A: dict, notes: list) -> dict:
    """The saved collection bases when they belong to the current maps, else recomputed."""
    from ..analysis import collection_bases

    off = {k: A for k, A in maps_A.items() if k[0] != k[1]}
    if st.bases_path.exists() or st.bases_path.is_symlink():
        try:
            if st.bases_path.is_symlink():
                raise StoreError("bases.npz is a symbolic link")
            bases, meta = load_bases(st.bases_path)
            if meta.get("maps_digest") == maps_digest(off):
                return bases
            notes.append("bases.npz does not match the current maps: bases recomputed")
        except Exception as exc:  # any unusable bases file is recomputed, never fatal
            why = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
            notes.append(f"bases.npz is unusable ({why}): bases recomputed")
    if not off:
        return {}
    return collection_bases(off, skip_missing=True)


def _store_notes(st: Store, stale: dict, damaged: list) -> list:
    """Remarks on a store: stale maps, unusable files, recorded failures."""
    notes = list(damaged)
    n_stale = sum(1 for why in stale.values() if why == OTHER_KEY)
    if n_stale:
        notes.append(f"{n_stale} stored maps are stale (other inputs or parameters) "
                     "and left out")
    fails, unusable = read_failures(st)
    notes += unusable
    notes += [f"shape {n} failed: {r['error']}" for n, r in fails["shapes"].items()]
    notes += [f"pair {s} -> {t} failed: {r['error']}" for (s, t), r in fails["maps"].items()]
    return notes


def _ground_truth_meshes(st: Store, gt_dir, shape_meta: dict, notes: list):
    """``(ground truth, {name: mesh})`` of the cached shapes that have ground truth."""
    if gt_dir is None:
        return {}, {}
    gt_dir = Path(gt_dir)
    gt = read_ground_truth(gt_dir, sorted(shape_meta))
    if not gt:
        notes.append(f"no <shape>.vts ground truth found in {gt_dir}")
    meshes = {}
    for n in gt:
        shape = st.load_shape(n, shape_meta[n]["key"])
        if shape is not None:
            meshes[n] = shape.mesh
    return gt, meshes


def _row(s: str, t: str, sm, basis_error: float, gt_lists: list) -> dict:
    from ..evaluate import scaled_sharpness, sharpness_ratio, validation_scores

    A = sm.A
    row = dict(source=s, target=t, N1=A.shape[0], N2=A.shape[1], lambda_=sm.lambda_,
               E_S_scaled=scaled_sharpness(A), x_uniform=sharpness_ratio(A), status=sm.status,
               solver=sm.solver, solve_s=float(sm.timings.get("solve", np.nan)),
               task_s=float(sm.timings.get("task", np.nan)), E_av=np.nan, E_max=np.nan,
               basis_error=basis_error)
    if gt_lists:
        v = validation_scores(A, sm.source_patches.labels, sm.target_patches.labels, gt_lists)
        row["E_av"], row["E_max"] = v.E_av, v.E_max
    return row


def _variants(A: np.ndarray, bs, bt, ks) -> list:
    """The map and its projections onto the first k vectors of both bases, as probabilities."""
    from ..analysis import project, to_probability

    out = [("maps", A)]
    if bs is None or bt is None:
        return out
    for x in ks:
        P = project(A, bs.first(min(x, bs.size)), bt.first(min(x, bt.size)))
        try:
            out.append((f"k={x}", to_probability(P)))
        except ParameterError:  # a projection with no positive mass has no probability form
            continue
    return out


def _rows_and_boxes(maps, gt, meshes, bases, names, E, ks) -> tuple[list, dict]:
    from ..evaluate import scaled_sharpness, validation_scores

    idx = {n: i for i, n in enumerate(names)}
    rows = []
    box = {lb: {"E_av": [], "E_s": []} for lb in ["maps"] + [f"k={x}" for x in ks]}
    for (s, t), sm in sorted(maps.items()):
        gt_lists = []
        if s in gt and t in gt and s in meshes and t in meshes:
            gt_lists = _gt_pairs_for(gt, s, t, meshes[s], meshes[t])
        err = float(E[idx[s], idx[t]]) if (s in idx and t in idx) else np.nan
        rows.append(_row(s, t, sm, err, gt_lists))
        if s == t:
            continue  # Figure 13 is about maps between different shapes
        sl, tl = sm.source_patches.labels, sm.target_patches.labels
        for label, M in _variants(sm.A, bases.get(s), bases.get(t), ks):
            box[label]["E_s"].append(scaled_sharpness(M))
            if gt_lists:
                box[label]["E_av"].append(validation_scores(M, sl, tl, gt_lists).E_av)
    box = {lb: {m: np.asarray(v) for m, v in d.items()} for lb, d in box.items() if d["E_s"]}
    return rows, box


def _write_tables(out: Path, rep: CollectionReport) -> list:
    rows = [list(rep.rows[0])]
    rows += [[f"{v:.6g}" if isinstance(v, float) else v for v in r.values()] for r in rep.rows]
    files = [_write_text(out / "pairs.csv", _csv(rows)),
             _write_text(out / "summary.txt", rep.text + "\n")]
    if rep.errors is not None:
        table = [["source\\target"] + list(rep.names)]
        table += [[n] + ["" if np.isnan(e) else f"{e:.6g}" for e in rep.errors[i]]
                  for i, n in enumerate(rep.names)]
        files.append(_write_text(out / "basis_errors.csv", _csv(table)))
    return files


def _write_figures(out: Path, rep: CollectionReport, n_maps: int) -> list:
    from ..viz.report import plot_basis_errors, plot_score_boxes

    files = []
    if rep.box:
        files.append(plot_score_boxes(rep.box, out / "scores_boxplot.png",
                                      f"{n_maps} maps, collection-basis projections"))
    if rep.errors is not None:
        files.append(plot_basis_errors(rep.names, rep.errors, rep.k, out / "basis_errors.png"))
    return files


def collection_report(store: str | os.PathLike, out: str | os.PathLike | None = None, *,
                      gt_dir: str | os.PathLike | None = None, k: int = 20,
                      ks=DEFAULT_KS, figures: bool = True) -> CollectionReport:
    """Summarise a collection store (see the module notes for what is written).

    Parameters
    ----------
    store : path-like
        A store written by :func:`softmaps.collection.compute_collection`.
    out : path-like, optional
        Output folder (default ``STORE/report``; created).
    gt_dir : path-like, optional
        Folder of ``<shape>.vts`` (and ``<shape>.sym.vts``) ground-truth files.
    k : int
        Basis vectors for the error matrix (Fig. 9d; paper: 20), capped at each basis size.
    ks : sequence of int
        Basis sizes of the projected maps in the box plots (Fig. 13).
    figures : bool
        Write the PNG figures (needs matplotlib).

    Returns
    -------
    CollectionReport

    Raises
    ------
    StoreError
        Not a store, or a store of another format.
    ParameterError
        Bad ``k`` / ``ks``, no current maps, a missing ground-truth folder.
    OutputError
        The output folder cannot be created.
    """
    from ..analysis import projection_errors

    k = check_int("k", k, 1)
    ks = sorted({check_int("basis size", x, 1) for x in ks})
    if gt_dir is not None and not Path(gt_dir).is_dir():
        raise ParameterError(f"ground-truth folder not found: {gt_dir}")
    if figures and importlib.util.find_spec("matplotlib") is None:
        raise ParameterError("the figures need matplotlib (pip install matplotlib), or pass "
                             "--no-figures")
    maps, shape_meta, stale, damaged = read_collection_maps(store)
    st = Store(store)
    notes = _store_notes(st, stale, damaged)
    if not maps:
        raise ParameterError(f"{st.root} holds no current maps to report on")
    out = Path(out) if out is not None else st.root / "report"
    if out.exists() and not out.is_dir():
        raise OutputError(f"output folder is a file: {out}")
    # Everything is read and computed before the output folder is created.
    gt, meshes = _ground_truth_meshes(st, gt_dir, shape_meta, notes)
    maps_A = {key: sm.A for key, sm in maps.items()}
    bases = _bases_for(st, maps_A, notes)
    with_bases = {key: A for key, A in maps_A.items() if key[0] in bases and key[1] in bases}
    names, E = projection_errors(with_bases, bases, k) if with_bases else ([], None)
    rows, box = _rows_and_boxes(maps, gt, meshes, bases, names, E, ks)
    rep = CollectionReport(rows=rows, names=list(names), errors=E, k=k, box=box, notes=notes)
    rep = dataclasses.replace(rep, text=_format(rep, shape_meta))
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise OutputError(f"cannot create {out}: {exc.strerror or exc}") from None
    files = _write_tables(out, rep)
    if figures:
        files += _write_figures(out, rep, len(maps))
    return dataclasses.replace(rep, files=files)


def _stat(rows: list, key: str) -> str:
    v = np.array([r[key] for r in rows], dtype=float)
    v = v[np.isfinite(v)]
    return f"median {np.median(v):.4g} (range {v.min():.4g} .. {v.max():.4g})" if len(v) else "n/a"


def _table(rep: CollectionReport, has_gt: bool) -> list:
    head = (f"{'source':<14} {'target':<14} {'N1xN2':>7} {'lambda*':>10} {'E_S':>7} "
            f"{'xunif':>6} {'status':<8} {'solve s':>8} {'task s':>7}")
    head += f" {'E_av':>6} {'E_max':>6}" if has_gt else ""
    lines = [head + f" {'err k=' + str(rep.k):>9}"]
    for r in rep.rows:
        line = (f"{r['source'][:14]:<14} {r['target'][:14]:<14} {r['N1']:>3}x{r['N2']:<3} "
                f"{r['lambda_']:>10.4g} {r['E_S_scaled']:>7.4f} {r['x_uniform']:>6.2f} "
                f"{r['status'][:8]:<8} {r['solve_s']:>8.2f} {r['task_s']:>7.2f}")
        if has_gt:
            line += f" {r['E_av']:>6.3f} {r['E_max']:>6.3f}"
        lines.append(line + f" {r['basis_error']:>9.3f}")
    return lines


def _format(rep: CollectionReport, shape_meta: dict) -> str:
    has_gt = any(np.isfinite(r["E_av"]) for r in rep.rows)
    lines = _table(rep, has_gt)
    rows = [r for r in rep.rows if r["source"] != r["target"]]
    lines += ["", f"maps        {len(rep.rows)} current ({len(rows)} between distinct shapes), "
                  f"{len(shape_meta)} shapes in the store"]
    if rows:
        lines += [f"lambda*     {_stat(rows, 'lambda_')}",
                  f"E_S scaled  {_stat(rows, 'E_S_scaled')}"]
        if has_gt:
            lines += [f"E_av        {_stat(rows, 'E_av')}   (uniform map: 1)",
                      f"E_max       {_stat(rows, 'E_max')}"]
        lines.append(f"solve s     {_stat(rows, 'solve_s')}; task s {_stat(rows, 'task_s')}")
    pre = [m.get("timings", {}).get("total") for m in shape_meta.values()]
    pre = [p for p in pre if p is not None]
    if pre:
        lines.append(f"preprocess  {sum(pre):.1f} s over {len(pre)} shapes "
                     f"({np.mean(pre):.2f} s each)")
    for lb, d in rep.box.items():
        bits = [f"E_S median {np.median(d['E_s']):.4f}"]
        if len(d["E_av"]):
            bits.insert(0, f"E_av median {np.median(d['E_av']):.3f}")
        lines.append(f"{lb:<11} " + ", ".join(bits))
    if rep.errors is not None:
        e = rep.errors[~np.eye(len(rep.names), dtype=bool)]
        e = e[np.isfinite(e)]
        if len(e):
            lines.append(f"basis error k={rep.k}: median {np.median(e):.3f}, max {e.max():.3f} "
                         "(off-diagonal)")
    lines += [f"note        {n}" for n in rep.notes]
    return "\n".join(lines)
