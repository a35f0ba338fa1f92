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
import io
import os
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ._io import atomic_path
from .errors import OutputError, ParameterError

DEFAULT_KS = (5, 10, 20)


@dataclass
class CollectionReport:
    """What :func:`collection_report` computed and wrote.

    rows : list of dict, one per map (the columns of ``pairs.csv``)
    names : shape names (rows/columns of ``errors``)
    errors : (n, n) relative projection errors (Fig. 9d), nan where no map
    k : basis size used for ``errors``
    box : {label: {"E_av": array, "E_s": array}} per map kind ("maps", "k=5", ...)
    files : written files
    notes : remarks (stale maps, failures, recomputed bases)
    """

    rows: list = field(default_factory=list)
    names: list = field(default_factory=list)
    errors: np.ndarray | None = None
    k: int = 0
    box: dict = field(default_factory=dict)
    files: list = field(default_factory=list)
    notes: list = field(default_factory=list)
    text: str = ""


def _ground_truth(gt_dir: Path, names) -> dict:
    """``{name: (direct ids, symmetric ids or None)}`` (0-based file vertex ids)."""
    from .evaluate import read_vts

    out = {}
    for n in names:
        p = gt_dir / f"{n}.vts"
        if not p.is_file():
            continue
        sym = gt_dir / f"{n}.sym.vts"
        out[n] = (read_vts(p), read_vts(sym) if sym.is_file() else None)
    return out


def _gt_pairs_for(gt: dict, s: str, t: str, src_mesh, tgt_mesh) -> list:
    from .evaluate import gt_pairs, to_mesh_indices

    xs, _ = gt[s]
    yt, ysym = gt[t]
    if len(xs) != len(yt):
        raise ParameterError(f"ground-truth files of {s} and {t} differ in length "
                             f"({len(xs)} vs {len(yt)} lines)")
    lists = [gt_pairs(xs, yt)]
    if ysym is not None and len(ysym) == len(xs):
        lists.append(gt_pairs(xs, ysym))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        lists = [to_mesh_indices(p, src_mesh, tgt_mesh) for p in lists]
    return [p for p in lists if len(p)]


def _write_text(path: Path, text: str) -> None:
    with atomic_path(path) as tmp:
        tmp.write_text(text)


def _figure(w: float, h: float):
    try:
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure
    except ImportError:
        raise ParameterError("the report's figures need matplotlib: pip install "
                             "'softmaps[viz]'") from None
    fig = Figure(figsize=(w, h), dpi=110)
    FigureCanvasAgg(fig)
    return fig


def _save_png(fig, path: Path) -> Path:
    with atomic_path(path, suffix=".png") as tmp:
        fig.savefig(tmp, format="png")
    return path


def _boxplot(ax, data, labels) -> None:
    # Empty groups (no ground truth for the projections) are drawn as nothing.
    data = [np.asarray(d, dtype=float) if len(d) else np.array([np.nan]) for d in data]
    ax.boxplot(data, positions=range(1, len(data) + 1))
    ax.set_xticks(range(1, len(data) + 1))
    ax.set_xticklabels(labels)


def plot_boxes(box: dict, path: Path, title: str = "") -> Path:
    """Figure 13: box plots of validation scores (a) and scaled sharpness (b)."""
    labels = list(box)
    has_v = any(len(b["E_av"]) for b in box.values())
    fig = _figure(10 if has_v else 5.5, 4.2)
    axes = fig.subplots(1, 2 if has_v else 1, squeeze=False)[0]
    i = 0
    if has_v:
        ax = axes[0]
        _boxplot(ax, [box[l]["E_av"] for l in labels], labels)
        ax.set_title("(a) validation score E_av (Eq. 5)")
        ax.set_ylim(0, 1.02)
        ax.axhline(1.0, color="0.6", lw=0.8, ls=":")
        i = 1
    ax = axes[i]
    _boxplot(ax, [box[l]["E_s"] for l in labels], labels)
    ax.set_title(("(b) " if has_v else "") + "scaled sharpness E_S (1 = permutation)")
    ax.set_ylim(bottom=0)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    return _save_png(fig, path)


def plot_errors(names, E: np.ndarray, k: int, path: Path, vmax: float = 0.25) -> Path:
    """Figure 9(d): the projection-error matrix as an image (0-25 % colour scale)."""
    n = len(names)
    size = min(12.0, 3.0 + 0.35 * n)
    fig = _figure(size + 1.2, size)
    ax = fig.subplots()
    im = ax.imshow(np.ma.masked_invalid(E), vmin=0.0, vmax=vmax, cmap="viridis")
    ax.set_xticks(range(n))
    ax.set_yticks(range(n))
    fs = 8 if n <= 20 else 6
    ax.set_xticklabels(names, rotation=90, fontsize=fs)
    ax.set_yticklabels(names, fontsize=fs)
    ax.set_xlabel("target")
    ax.set_ylabel("source")
    ax.set_title(f"relative L2 error of the projection on k = {k} collection-basis vectors\n"
                 "(k capped at each basis size)", fontsize=9)
    cb = fig.colorbar(im, ax=ax, fraction=0.046, pad=0.04)
    cb.set_label("error (clipped at 25 %)")
    fig.tight_layout()
    return _save_png(fig, path)


def _bases_for(store, maps_A: dict, report_notes: list):
    """Saved collection bases when they belong to the current maps, else recomputed."""
    from .analysis import collection_bases
    from .collection import load_bases
    from .collection_store import digest

    off = {k: A for k, A in maps_A.items() if k[0] != k[1]}
    want = digest(sorted(f"{s}/{t}" for s, t in off))
    path = Path(store) / "bases.npz"
    if path.is_file():
        try:
            bases, meta = load_bases(path)
            if meta.get("maps_digest") == want:
                return bases
        except Exception:
            pass
        report_notes.append("bases.npz does not match the current maps: bases recomputed")
    if not off:
        return {}
    return collection_bases(off, skip_missing=True)


def collection_report(store: str | os.PathLike, out: str | os.PathLike | None = None, *,
                      gt_dir: str | os.PathLike | None = None, k: int = 20,
                      ks=DEFAULT_KS, figures: bool = True) -> CollectionReport:
    """Summarise a collection store (see the module notes for what is written).

    Parameters
    ----------
    store : path of a store written by :func:`softmaps.compute_collection`
    out : output folder (default ``STORE/report``; created)
    gt_dir : folder of ``<shape>.vts`` (and ``<shape>.sym.vts``) ground-truth files
    k : basis vectors for the error matrix (Fig. 9d; paper: 20), capped at each basis size
    ks : basis sizes of the projected maps in the box plots (Fig. 13)
    figures : write the PNG figures
    """
    from .analysis import project, projection_errors, to_probability
    from .collection import load_collection_maps
    from .collection_store import Store
    from .evaluate import scaled_sharpness, sharpness_ratio, validation_scores

    if not isinstance(k, (int, np.integer)) or k < 1:
        raise ParameterError(f"k must be a positive integer, got {k!r}")
    ks = sorted({int(x) for x in ks})
    if any(x < 1 for x in ks):
        raise ParameterError("basis sizes must be >= 1")
    maps, shape_meta, stale = load_collection_maps(store)
    st = Store(store)
    rep = CollectionReport()
    if stale:
        rep.notes.append(f"{len(stale)} stored maps are stale (other inputs or parameters) "
                         "and left out")
    fails = st.failures()
    for n, r in fails["shapes"].items():
        rep.notes.append(f"shape {n} failed: {r.get('error')}")
    for (s, t), r in fails["maps"].items():
        rep.notes.append(f"pair {s} -> {t} failed: {r.get('error')}")
    if not maps:
        raise ParameterError(f"{st.root} holds no current maps to report on")
    out = Path(out) if out is not None else st.root / "report"
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise OutputError(f"cannot create {out}: {exc.strerror or exc}") from None

    gt, meshes = {}, {}
    if gt_dir is not None:
        gt_dir = Path(gt_dir)
        if not gt_dir.is_dir():
            raise ParameterError(f"ground-truth folder not found: {gt_dir}")
        gt = _ground_truth(gt_dir, sorted(shape_meta))
        if not gt:
            rep.notes.append(f"no <shape>.vts ground truth found in {gt_dir}")
        for n in gt:
            shape = st.load_shape(n, shape_meta[n]["key"])
            if shape is not None:
                meshes[n] = shape.mesh

    maps_A = {key: sm.A for key, sm in maps.items()}
    bases = _bases_for(st.root, maps_A, rep.notes)
    with_bases = {key: A for key, A in maps_A.items() if key[0] in bases and key[1] in bases}
    if with_bases:
        names, E = projection_errors(with_bases, bases, k)
        idx = {n: i for i, n in enumerate(names)}
    else:
        names, E, idx = [], None, {}
    rep.names, rep.errors, rep.k = names, E, k

    labels_box = ["maps"] + [f"k={x}" for x in ks]
    rep.box = {l: {"E_av": [], "E_s": []} for l in labels_box}
    for (s, t), sm in sorted(maps.items()):
        A = sm.A
        ctx = sm.metadata.get("collection", {})
        row = dict(source=s, target=t, N1=A.shape[0], N2=A.shape[1],
                   lambda_=sm.lambda_, E_S_scaled=scaled_sharpness(A),
                   x_uniform=sharpness_ratio(A), status=sm.status, solver=sm.solver,
                   solve_s=float(sm.timings.get("solve", np.nan)),
                   task_s=float(sm.timings.get("task", np.nan)),
                   E_av=np.nan, E_max=np.nan,
                   basis_error=float(E[idx[s], idx[t]]) if (s in idx and t in idx) else np.nan)
        del ctx
        pairs_list = []
        if s in gt and t in gt and s in meshes and t in meshes:
            pairs_list = _gt_pairs_for(gt, s, t, meshes[s], meshes[t])
        sl, tl = sm.source_patches.labels, sm.target_patches.labels
        if pairs_list:
            v = validation_scores(A, sl, tl, pairs_list)
            row["E_av"], row["E_max"] = v["E_av"], v["E_max"]
        rep.rows.append(row)
        if s == t:
            continue  # Figure 13 is about maps between different shapes
        variants = [("maps", A)]
        if s in bases and t in bases:
            for x in ks:
                P = project(A, bases[s].first(min(x, bases[s].size)),
                            bases[t].first(min(x, bases[t].size)))
                try:
                    variants.append((f"k={x}", to_probability(P)))
                except ParameterError:
                    pass
        for label, M in variants:
            rep.box[label]["E_s"].append(scaled_sharpness(M))
            if pairs_list:
                rep.box[label]["E_av"].append(validation_scores(M, sl, tl, pairs_list)["E_av"])
    rep.box = {l: {m: np.asarray(v) for m, v in d.items()} for l, d in rep.box.items()
               if len(d["E_s"])}

    rep.text = _format(rep, shape_meta, st)
    cols = list(rep.rows[0])
    buf = io.StringIO()
    w = csv.writer(buf)
    w.writerow(cols)
    for r in rep.rows:
        w.writerow([f"{v:.6g}" if isinstance(v, float) else v for v in r.values()])
    _write_text(out / "pairs.csv", buf.getvalue())
    _write_text(out / "summary.txt", rep.text + "\n")
    rep.files += [out / "pairs.csv", out / "summary.txt"]
    if E is not None:
        buf = io.StringIO()
        w = csv.writer(buf)
        w.writerow(["source\\target"] + list(names))
        for i, n in enumerate(names):
            w.writerow([n] + ["" if np.isnan(e) else f"{e:.6g}" for e in E[i]])
        _write_text(out / "basis_errors.csv", buf.getvalue())
        rep.files.append(out / "basis_errors.csv")
    if figures:
        if rep.box:
            rep.files.append(plot_boxes(rep.box, out / "scores_boxplot.png",
                                        f"{len(maps)} maps, collection-basis projections"))
        if E is not None:
            rep.files.append(plot_errors(names, E, k, out / "basis_errors.png"))
    return rep


def _format(rep: CollectionReport, shape_meta: dict, st) -> str:
    lines = []
    has_gt = any(np.isfinite(r["E_av"]) for r in rep.rows)
    head = (f"{'source':<14} {'target':<14} {'N1xN2':>7} {'lambda*':>10} {'E_S':>7} "
            f"{'xunif':>6} {'status':<8} {'solve s':>8} {'task s':>7}")
    head += f" {'E_av':>6} {'E_max':>6}" if has_gt else ""
    head += f" {'err k=' + str(rep.k):>9}"
    lines.append(head)
    for r in rep.rows:
        line = (f"{r['source'][:14]:<14} {r['target'][:14]:<14} {r['N1']:>3}x{r['N2']:<3} "
                f"{r['lambda_']:>10.4g} {r['E_S_scaled']:>7.4f} {r['x_uniform']:>6.2f} "
                f"{r['status'][:8]:<8} {r['solve_s']:>8.2f} {r['task_s']:>7.2f}")
        if has_gt:
            line += f" {r['E_av']:>6.3f} {r['E_max']:>6.3f}"
        line += f" {r['basis_error']:>9.3f}"
        lines.append(line)
    rows = [r for r in rep.rows if r["source"] != r["target"]]
    lines.append("")
    lines.append(f"maps        {len(rep.rows)} current ({len(rows)} between distinct shapes), "
                 f"{len(shape_meta)} shapes in the store")
    if rows:
        def stat(key):
            v = np.array([r[key] for r in rows], dtype=float)
            v = v[np.isfinite(v)]
            return (f"median {np.median(v):.4g} (range {v.min():.4g} .. {v.max():.4g})"
                    if len(v) else "n/a")
        lines.append(f"lambda*     {stat('lambda_')}")
        lines.append(f"E_S scaled  {stat('E_S_scaled')}")
        if has_gt:
            lines.append(f"E_av        {stat('E_av')}   (uniform map: 1)")
            lines.append(f"E_max       {stat('E_max')}")
        lines.append(f"solve s     {stat('solve_s')}; task s {stat('task_s')}")
    pre = [m.get("timings", {}).get("total") for m in shape_meta.values()]
    pre = [p for p in pre if p is not None]
    if pre:
        lines.append(f"preprocess  {sum(pre):.1f} s over {len(pre)} shapes "
                     f"({np.mean(pre):.2f} s each)")
    if rep.box:
        for l, d in rep.box.items():
            bits = [f"E_S median {np.median(d['E_s']):.4f}"]
            if len(d["E_av"]):
                bits.insert(0, f"E_av median {np.median(d['E_av']):.3f}")
            lines.append(f"{l:<11} " + ", ".join(bits))
    if rep.errors is not None:
        off = ~np.eye(len(rep.names), dtype=bool)
        e = rep.errors[off]
        e = e[np.isfinite(e)]
        if len(e):
            lines.append(f"basis error k={rep.k}: median {np.median(e):.3f}, max {e.max():.3f} "
                         "(off-diagonal)")
    for n in rep.notes:
        lines.append(f"note        {n}")
    return "\n".join(lines)
