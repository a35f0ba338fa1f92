"""The HTML viewer, the static figures, ``softmaps view`` and ``softmaps demo``."""
from __future__ import annotations

import base64
import json
import re
import warnings

import numpy as np
import pytest

pytest.importorskip("plotly")
pytest.importorskip("matplotlib")

from softmaps.cli.example import write_off  # noqa: E402
from softmaps.cli.main import main  # noqa: E402
from softmaps.errors import MapFileError, OutputError, ParameterError  # noqa: E402
from softmaps.examples import example_shape  # noqa: E402
from softmaps.mesh import load_mesh  # noqa: E402
from softmaps.softmap import SoftMap, soft_map  # noqa: E402
from softmaps.viz import (PALETTE, boundary_segments, hex_to_rgb, plot_basis,  # noqa: E402
                          plot_lambda_sweep, plot_panel, plot_singular_values, superpose,
                          view_html, write_view_html)

N_PATCHES = 10


@pytest.fixture(scope="module")
def case(tmp_path_factory):
    """Two OFF files of the example pair, their meshes and a small soft map saved beside."""
    d = tmp_path_factory.mktemp("viz")
    paths = []
    for pose in ("a", "b"):
        m = example_shape(pose)
        paths.append(d / f"figure_{pose}.off")
        write_off(paths[-1], m.V, m.F)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        src, tgt = load_mesh(paths[0]), load_mesh(paths[1])
        sm = soft_map(src, tgt, N_PATCHES)
    sm.save(d / "map.npz")
    return dict(dir=d, source_path=paths[0], target_path=paths[1], source=src, target=tgt,
                sm=sm, map=d / "map.npz")


def _read_png(path):
    from matplotlib.image import imread

    img = imread(str(path))
    return (img[..., :3] * 255).round().astype(np.int64)


def _svg(path):
    """Root element of an SVG file, its size in points and every fill/stroke colour used."""
    import xml.etree.ElementTree as ET

    root = ET.parse(path).getroot()
    assert root.tag == "{http://www.w3.org/2000/svg}svg"
    size = tuple(float(root.get(k).removesuffix("pt")) for k in ("width", "height"))
    text = path.read_text()
    colours = set(re.findall(r"(?:fill|stroke):\s*(#[0-9a-f]{6})", text))
    return root, size, colours


def _pdf_page_size(path):
    """``(width, height)`` in points of the single page of a PDF file."""
    data = path.read_bytes()
    assert data.startswith(b"%PDF-") and data.rstrip().endswith(b"%%EOF")
    boxes = re.findall(rb"/MediaBox\s*\[\s*0\s+0\s+([\d.]+)\s+([\d.]+)\s*\]", data)
    assert len(boxes) == 1
    return tuple(float(x) for x in boxes[0])


def _hue_pixels(img, colour, tol=0.04):
    """Pixels whose colour is ``colour`` up to shading (a common factor)."""
    c = hex_to_rgb(colour) * 255
    m = img.max(axis=2, keepdims=True)
    ok = m[..., 0] > 40
    ratio = img / np.maximum(m, 1)
    return int((ok & (np.abs(ratio - c / c.max()).max(axis=2) < tol)).sum())


# -- static figures ----------------------------------------------------------------------

def test_panel_png_size_and_patch_colours(case, tmp_path):
    sm = case["sm"]
    out = plot_panel(sm, case["source"], case["target"], tmp_path / "panel.png",
                     patches=[0, 3, 7], size=(900, 700))
    img = _read_png(out)
    assert img.shape == (700, 900, 3)
    assert (img.min(axis=2) < 230).mean() > 0.1  # a drawing, not a blank page
    assert img.std() > 20
    for k in range(3):  # every selected source patch appears in its own colour
        assert _hue_pixels(img, PALETTE[k]) > 100, PALETTE[k]
    assert _hue_pixels(img, PALETTE[5]) < 20  # a colour not used stays absent
    assert not list(tmp_path.glob(".*"))  # no temporary file left behind


def test_panel_svg_pdf_and_views(case, tmp_path):
    sm, s, t = case["sm"], case["source"], case["target"]
    svg = plot_panel(sm, s, t, tmp_path / "p.svg", patches=[1, 4], views=("back",),
                     separate=False, size=(800, 600))
    root, size, colours = _svg(svg)
    assert size == pytest.approx((800 * 0.72, 600 * 0.72))  # 100 dpi, 72 points per inch
    # Two surfaces of many triangles each, and the legend swatches in the first two colours.
    assert len(root.findall(".//{http://www.w3.org/2000/svg}path")) > 1000
    assert {PALETTE[0], PALETTE[1]} <= colours and PALETTE[2] not in colours
    pdf = plot_panel(sm, s, t, tmp_path / "p.pdf", views=[(30, 10)], separate=False,
                     title="a title", size=(1000, 700), dpi=50)
    assert _pdf_page_size(pdf) == pytest.approx((1000 / 50 * 72, 700 / 50 * 72))
    with pytest.raises(ParameterError):
        plot_panel(sm, s, t, tmp_path / "p.jpg")
    with pytest.raises(ParameterError):
        plot_panel(sm, s, t, tmp_path / "p.png", patches=[N_PATCHES])
    with pytest.raises(ParameterError):
        plot_panel(sm, s, t, tmp_path / "p.png", views=["sideways"])
    with pytest.raises(MapFileError):
        plot_panel(sm, t, s, tmp_path / "p.png")
    with pytest.raises(ParameterError, match="figure width"):
        plot_panel(sm, s, t, tmp_path / "p.png", size=(100, None))
    with pytest.raises(ParameterError, match="separate"):
        plot_panel(sm, s, t, tmp_path / "p.png", separate="no")
    assert not (tmp_path / "p.png").exists()


def test_sweep_singular_values_basis(case, tmp_path):
    lam = np.logspace(0, 3, 9)
    out = plot_lambda_sweep(lam, 1 / (1 + lam), np.minimum(1, 30 / lam), 30.0,
                            tmp_path / "sweep.png", size=(640, 400))
    img = _read_png(out)
    assert img.shape == (400, 640, 3)
    for colour in ("#1f77b4", "#d62728"):  # the E_phi and E_cont curves
        assert _hue_pixels(img, colour) > 200, colour
    with pytest.raises(ParameterError):
        plot_lambda_sweep(lam, lam[:-1], lam, None, tmp_path / "bad.png")
    with pytest.raises(ParameterError):
        plot_lambda_sweep(lam, lam * np.nan, lam, None, tmp_path / "bad.png")
    sm = case["sm"]
    U, s, _ = np.linalg.svd(sm.A - sm.A.mean())
    out = plot_singular_values(s, tmp_path / "sv.svg")
    _, size, colours = _svg(out)
    assert size == pytest.approx((800 * 0.72, 500 * 0.72)) and "#1f77b4" in colours
    with pytest.raises(ParameterError):
        plot_singular_values(-s, tmp_path / "bad.png")
    src = case["source"]
    out = plot_basis(src.V, src.F, sm.source_patches.labels, U, tmp_path / "basis.png",
                     n_show=4, values=s, ncols=2)
    img = _read_png(out)
    assert img.shape == (330 * 2 + 110, 260 * 2, 3)  # a 2 x 2 grid and the colour bar
    # Both ends of the diverging colour map appear (every vector has both signs).
    reds = (img[..., 0] > img[..., 2] + 60).sum()
    blues = (img[..., 2] > img[..., 0] + 60).sum()
    assert reds > 1000 and blues > 1000
    with pytest.raises(ParameterError):
        plot_basis(src.V, src.F, sm.source_patches.labels[:-1], U, tmp_path / "bad.png")
    assert not (tmp_path / "bad.png").exists()


def test_superpose_rule():
    labels = np.array([0, 1, 2, 2])
    d = np.array([[1.0, 0.5, 0.0], [0.0, 0.2, 0.4]])
    rgb = superpose(d, labels)
    base = hex_to_rgb("#d9d9d9")
    assert np.allclose(rgb[0], hex_to_rgb(PALETTE[0]))  # peak of the first
    assert np.allclose(rgb[1], 0.5 * base + 0.5 * hex_to_rgb(PALETTE[0]))  # a tie: the first
    assert np.allclose(rgb[2], hex_to_rgb(PALETTE[1]))  # peak of the second
    assert np.allclose(superpose(d[1:], labels, colours=[3])[2], hex_to_rgb(PALETTE[3]))


def test_boundary_segments_lie_between_patches(case):
    src, sm = case["source"], case["sm"]
    labels = sm.source_patches.labels
    seg = boundary_segments(src.V, src.F, labels)
    L = labels[src.F]
    n_patches_in_face = 1 + (L[:, 0] != L[:, 1]) + ((L[:, 2] != L[:, 0]) & (L[:, 2] != L[:, 1]))
    # One segment per triangle cut by two patches, three per triangle where three meet.
    assert len(seg) == (n_patches_in_face == 2).sum() + 3 * (n_patches_in_face == 3).sum() > 50
    assert seg.shape[1:] == (2, 3)
    assert (np.linalg.norm(seg[:, 0] - seg[:, 1], axis=1) > 0).all()
    lo, hi = src.V.min(axis=0), src.V.max(axis=0)
    assert ((seg >= lo - 1e-12) & (seg <= hi + 1e-12)).all()


# -- the HTML viewer ---------------------------------------------------------------------

def _payload(text):
    m = re.search(r'<script type="application/json" id="softmaps-data">(.*?)</script>', text,
                  re.S)
    assert m
    return json.loads(m.group(1))


def test_html_is_self_contained(case, tmp_path):
    sm = case["sm"]
    out = write_view_html(sm, case["source"], case["target"], tmp_path / "v.html")
    text = out.read_text(encoding="utf-8")
    assert not re.search(r"<script[^>]*\bsrc\s*=", text, re.I)
    assert not re.search(r"<link[^>]*href\s*=\s*[\"']?https?://", text, re.I)
    assert not re.search(r"<(img|iframe)[^>]*src\s*=\s*[\"']?https?://", text, re.I)
    assert "plotly.js v" in text[:200000]  # the library itself is embedded
    data = _payload(text)
    A = np.frombuffer(base64.b64decode(data["A"]), "<f8").reshape(data["N1"], data["N2"])
    assert np.array_equal(A, sm.A)
    s = data["sides"]["source"]
    labels = np.frombuffer(base64.b64decode(s["labels"]), "<" + s["ldtype"])
    assert np.array_equal(labels, sm.source_patches.labels)
    assert s["nv"] == case["source"].n_vertices
    # Compact: the embedded data is a small part of the page beside plotly.js.
    assert len(text) - len(json.dumps(data)) > 3e6 and len(json.dumps(data)) < 1e6


def test_html_mismatch(case, tmp_path):
    sm, s, t = case["sm"], case["source"], case["target"]
    with pytest.raises(MapFileError, match="swapped"):
        view_html(sm, t, s)
    other = example_shape("b", resolution=0.06)
    with pytest.raises(MapFileError, match="target mesh"):
        write_view_html(sm, s, other, tmp_path / "v.html")
    assert not list(tmp_path.iterdir())


# -- command line ------------------------------------------------------------------------

def test_cli_view(case, tmp_path, capsys):
    out = tmp_path / "v.html"
    png = tmp_path / "p.png"
    rc = main(["view", str(case["map"]), str(case["source_path"]), str(case["target_path"]),
               "-o", str(out), "--png", str(png), "--show", "1", "2"])
    assert rc == 0
    data = _payload(out.read_text(encoding="utf-8"))
    assert (data["N1"], data["N2"]) == case["sm"].A.shape
    img = _read_png(png)
    assert img.shape[1] == 1200  # the panel's default width
    assert _hue_pixels(img, PALETTE[0]) > 100 and _hue_pixels(img, PALETTE[1]) > 100
    assert _hue_pixels(img, PALETTE[2]) < 20  # two patches shown, two colours
    assert "wrote" in capsys.readouterr().out


def _fails(capsys, argv, *, contains):
    rc = main(argv)
    err = capsys.readouterr().err.strip()
    assert rc == 2
    assert len(err.splitlines()) == 1 and err.startswith("softmaps: error:"), err
    assert contains in err, err


def test_cli_view_bad_input(case, tmp_path, capsys):
    src, tgt, mp = str(case["source_path"]), str(case["target_path"]), str(case["map"])
    out = tmp_path / "v.html"
    _fails(capsys, ["view", mp, tgt, src, "-o", str(out)], contains="swapped")
    other = tmp_path / "other.off"
    m = example_shape("b", resolution=0.06)
    write_off(other, m.V, m.F)
    _fails(capsys, ["view", mp, src, str(other), "-o", str(out)], contains="target mesh")
    corrupt = tmp_path / "corrupt.npz"
    corrupt.write_bytes(b"PK\x03\x04 not really a zip file")
    _fails(capsys, ["view", str(corrupt), src, tgt, "-o", str(out)], contains="npz")
    foreign = tmp_path / "foreign.npz"
    np.savez(foreign, x=np.arange(3))
    _fails(capsys, ["view", str(foreign), src, tgt, "-o", str(out)],
           contains="not a soft-map file")
    # Labels that do not match the counts stored with the map.
    with np.load(case["map"]) as z:
        d = {k: z[k] for k in z.files}
    d["source_labels"] = d["source_labels"][:-5]
    bad = tmp_path / "badlabels.npz"
    np.savez(bad, **d)
    _fails(capsys, ["view", str(bad), src, tgt, "-o", str(out)], contains="labels")
    _fails(capsys, ["view", mp, src, tgt, "-o", str(tmp_path / "nowhere" / "v.html")],
           contains="does not exist")
    _fails(capsys, ["view", mp, src, tgt, "-o", str(out), "--png", str(tmp_path / "p.gif")],
           contains=".png")
    _fails(capsys, ["view", mp, src, tgt, "-o", str(out), "--show", "99"], contains="patch")
    assert sorted(p.name for p in tmp_path.iterdir()) == [
        "badlabels.npz", "corrupt.npz", "foreign.npz", "other.off"]


@pytest.mark.slow
def test_demo_end_to_end(tmp_path, capsys):
    out = tmp_path / "demo"
    assert main(["demo", "--out", str(out), "--patches", "8", "-q"]) == 0
    names = sorted(p.name for p in out.iterdir())
    assert names == ["panel.png", "softmap.npz", "view.html"]
    sm = SoftMap.load(out / "softmap.npz")
    assert sm.A.shape == (8, 8)
    np.testing.assert_allclose(sm.A.sum(), 1.0)
    img = _read_png(out / "panel.png")
    assert _hue_pixels(img, PALETTE[0]) > 100  # at least one patch drawn in its colour
    data = _payload((out / "view.html").read_text(encoding="utf-8"))
    A = np.frombuffer(base64.b64decode(data["A"]), "<f8").reshape(data["N1"], data["N2"])
    np.testing.assert_array_equal(A, sm.A)
    text = capsys.readouterr().out
    assert "view.html" in text and "open" in text


def test_demo_unwritable(tmp_path, capsys):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    _fails(capsys, ["demo", "--out", str(blocker), "-q"], contains="not a folder")
    _fails(capsys, ["demo", "--out", str(tmp_path / "a" / "b"), "-q"], contains="does not exist")
    ro = tmp_path / "ro"
    ro.mkdir()
    (ro / "view.html").mkdir()  # a folder where an output file must go
    _fails(capsys, ["demo", "--out", str(ro), "-q"], contains="folder")
    assert [p.name for p in ro.iterdir()] == ["view.html"]
    assert not (tmp_path / "a").exists()
    with pytest.raises(OutputError):
        write_view_html(None, None, None, tmp_path / "x" / "v.html")  # checked before all
