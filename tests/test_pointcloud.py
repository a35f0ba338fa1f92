"""Point clouds as input: readers, validation, geometry, patches, maps, figures and the CLI."""
import warnings

import numpy as np
import pytest
from scipy.sparse.csgraph import connected_components
import scipy.sparse as sp
from scipy.spatial.transform import Rotation

import softmaps
from softmaps import MeshError, ParameterError, load_mesh
from softmaps._files import show_path
from softmaps.cli.main import main
from softmaps.evaluate import expected_geodesic_error
from softmaps.mesh import as_mesh, make_mesh
from softmaps.mesh_files import read_mesh_file
from softmaps.patches import GeodesicSolver
from softmaps.pointcloud import MIN_POINTS, knn_edges, make_point_cloud, validate_points
from softmaps.preprocess import preprocess
from softmaps.spectral import spectrum
from conftest import mirror_map


def sphere_points(n: int, radius: float = 1.0) -> np.ndarray:
    """A Fibonacci lattice on the sphere: near-uniform, deterministic, no duplicates."""
    k = np.arange(n) + 0.5
    z = 1 - 2 * k / n
    phi = np.pi * (1 + 5 ** 0.5) * k
    r = np.sqrt(1 - z * z)
    return radius * np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=1)


@pytest.fixture(scope="module")
def coarse():
    """The built-in figure, coarse (about 700 vertices): quick to preprocess."""
    return softmaps.example_pair(resolution=0.08)


def one_line(info, path=None):
    msg = str(info.value)
    assert "\n" not in msg, msg
    if path is not None:
        assert show_path(path) in msg, msg
    return msg


def write(tmp_path, name, data):
    path = tmp_path / name
    path.write_bytes(data if isinstance(data, bytes) else data.encode())
    return path


def ply_points(V, fmt="ascii", face_element=False):
    head = (f"ply\nformat {fmt} 1.0\nelement vertex {len(V)}\nproperty double x\n"
            "property double y\nproperty double z\n"
            + ("element face 0\nproperty list uchar int vertex_indices\n" if face_element else "")
            + "end_header\n")
    if fmt == "ascii":
        return (head + "".join("%.17g %.17g %.17g\n" % tuple(v) for v in V)).encode()
    return head.encode() + np.asarray(V, "<f8").tobytes()


# --- readers ------------------------------------------------------------------------------


def test_point_files_read_exactly(tmp_path):
    V = sphere_points(40) * 3.0
    text = "".join("%.17g %.17g %.17g\n" % tuple(v) for v in V)
    files = {
        "a.xyz": "# x y z\n" + text,
        "a.txt": "".join("%.17g %.17g %.17g 0 0 1 255\n" % tuple(v) for v in V),  # extra columns
        "a.ply": ply_points(V), "b.ply": ply_points(V, "binary_little_endian", True),
        "a.obj": "".join("v %.17g %.17g %.17g\n" % tuple(v) for v in V) + "l 1 2\n",
        "a.off": f"OFF\n{len(V)} 0 0\n" + text,
    }
    np.save(tmp_path / "a.npy", V)
    paths = [write(tmp_path, n, d) for n, d in files.items()] + [tmp_path / "a.npy"]
    for path in paths:
        Vr, Fr = read_mesh_file(path)
        assert Fr.shape == (0, 3), path
        np.testing.assert_array_equal(Vr, V, err_msg=str(path))
    np.save(tmp_path / "i.npy", np.round(V * 1000).astype(np.int32))  # integers are accepted
    np.testing.assert_array_equal(read_mesh_file(tmp_path / "i.npy")[0], np.round(V * 1000))
    m = load_mesh(tmp_path / "a.xyz")
    assert m.kind == "points" and m.is_point_cloud and m.name == "a.xyz"
    assert m.n_vertices == len(V) and m.n_faces == 0


@pytest.mark.parametrize("name, data, match", [
    ("word.xyz", "0 0 0\n1 0 x\n", "line 2: coordinate value 'x' is not a number"),
    ("comma.xyz", "0,0,0\n", "line 1: point has 1 values, expected x y z"),
    ("ragged.xyz", "0 0 0\n1 0 0 1\n", "line 2: point has 4 values, the first point 3"),
    ("inf.xyz", "0 0 0\n1 inf 0\n", "line 2: coordinate value 'inf' is not finite"),
    ("nan.txt", "nan 0 0\n", "line 1: coordinate value 'nan' is not finite"),
    ("extra.xyz", "0 0 0 red\n", "line 1: extra column value 'red' is not a number"),
    ("comments.xyz", "# only a comment\n", "holds no points"),
    ("empty.xyz", "", "file is empty"),
    ("garbage.npy", b"\x93NUMPY garbage", "is not a readable NumPy .npy file"),
])
def test_bad_point_files(tmp_path, name, data, match):
    path = write(tmp_path, name, data)
    with pytest.raises(MeshError, match=match) as info:
        read_mesh_file(path)
    one_line(info, path)


def test_bad_npy_arrays(tmp_path):
    cases = {"shape.npy": np.zeros((5, 2)), "flat.npy": np.zeros(9),
             "object.npy": np.array([[0, 0, 0]], dtype=object),
             "complex.npy": np.zeros((4, 3), complex),
             "nan.npy": np.array([[0, 0, 0], [0, np.nan, 0]])}
    matches = {"shape.npy": r"shape \(5, 2\), expected \(n, 3\)", "flat.npy": r"shape \(9,\)",
               "object.npy": "not a readable NumPy|dtype object", "complex.npy": "dtype complex",
               "nan.npy": "1 points have a coordinate that is not finite .the first is row 1"}
    for name, arr in cases.items():
        np.save(tmp_path / name, arr, allow_pickle=True)
        with pytest.raises(MeshError, match=matches[name]) as info:
            read_mesh_file(tmp_path / name)
        one_line(info, tmp_path / name)


# --- validation ---------------------------------------------------------------------------


def test_bad_clouds_are_refused_on_one_line():
    P = sphere_points(200)
    cases = [
        (P[:MIN_POINTS - 1], MeshError, f"{MIN_POINTS - 1} points; at least {MIN_POINTS}"),
        (np.vstack([P, P[:3]]), MeshError, "3 points repeat an earlier point exactly"),
        (np.vstack([P, [[np.nan, 0, 0]]]), MeshError, "1 points have NaN or infinite"),
        (np.vstack([P, [[0, np.inf, 0]]]), MeshError, "NaN or infinite"),
        (P * [1.0, 1.0, 0.0] + [0, 0, 5.0], MeshError, None),  # flattened: duplicates or plane
        (np.c_[np.arange(50.0), 2 * np.arange(50.0), -np.arange(50.0)], MeshError,
         "all points lie on a line"),
        (np.c_[np.random.default_rng(0).random((60, 2)), np.zeros(60)] @
         Rotation.from_euler("xyz", [0.3, 0.2, 0.1]).as_matrix().T, MeshError,
         "all points lie on a plane"),
        (P[:, :2], MeshError, r"shape \(n, 3\)"),
        (P.astype(str), MeshError, "not a real-valued"),
    ]
    for arr, exc, match in cases:
        with pytest.raises(exc, match=match) as info:
            make_point_cloud(arr, name="cloud")
        assert one_line(info).startswith("cloud")
    with pytest.raises(ParameterError, match=r"n_neighbors \(200\) must be below the point "
                                             r"count of cloud \(200\)"):
        make_point_cloud(P, n_neighbors=200, name="cloud")
    with pytest.raises(ParameterError, match="graph_neighbors"):
        make_point_cloud(P, graph_neighbors=500, name="cloud")
    with pytest.raises(ParameterError, match="graph_neighbors"):
        make_point_cloud(P, graph_neighbors=0)


def test_disconnected_cloud_refused_or_largest_kept():
    big, small = sphere_points(300), sphere_points(100) + [10.0, 0, 0]
    P = np.vstack([small, big])
    with pytest.raises(MeshError, match="graph of the points has 2 connected components") as info:
        make_point_cloud(P, name="two")
    one_line(info)
    with pytest.warns(UserWarning, match="kept the largest of 2 connected components"):
        m = make_point_cloud(P, keep_largest=True, name="two")
    np.testing.assert_array_equal(m.original_index, np.arange(100, 400))
    ref = make_point_cloud(big)
    np.testing.assert_array_equal(m.V, ref.V)  # the kept part is the cloud of its points alone


def test_mass_sums_to_one_and_scale_is_removed():
    P = np.round(sphere_points(500) * 2 ** 20) / 2 ** 20  # on a binary grid: moves are exact
    m = make_point_cloud(P)
    assert m.vertex_areas().shape == (500,) and (m.vertex_areas() > 0).all()
    assert abs(m.area - 1.0) < 1e-12
    # A power-of-two scaled, translated copy is the same cloud after centring and scaling.
    m2 = make_point_cloud(P * 2.0 ** 40 + 2.0 ** 41)
    np.testing.assert_array_equal(m2.V, m.V)
    # A unit-area sphere: the cloud's rescaled radius is that of the sphere of area 1.
    r = np.linalg.norm(m.V - m.V.mean(axis=0), axis=1)
    assert abs(r.mean() - 1 / np.sqrt(4 * np.pi)) < 0.01 / np.sqrt(4 * np.pi)


def test_as_mesh_accepts_point_arrays():
    import trimesh

    P = sphere_points(100)
    for obj in (P, (P, np.zeros((0, 3), int)), trimesh.PointCloud(P)):
        m = as_mesh(obj, name="pts")
        assert m.kind == "points" and m.n_vertices == 100
        np.testing.assert_array_equal(m.V, make_point_cloud(P).V)


# --- geometry -----------------------------------------------------------------------------


def test_sphere_spectrum_has_the_multiplicities_of_the_sphere():
    m = make_point_cloud(sphere_points(2000))
    ev = spectrum(m.V, m.F, 16, n_neighbors=m.n_neighbors).evals
    # Unit area: radius r with 4 pi r^2 = 1, eigenvalues l (l + 1) / r^2 = 4 pi l (l + 1).
    assert abs(ev[0]) < 1e-8
    np.testing.assert_allclose(ev[1:4], 8 * np.pi, rtol=0.03)
    np.testing.assert_allclose(ev[4:9], 24 * np.pi, rtol=0.03)
    np.testing.assert_allclose(ev[9:16], 48 * np.pi, rtol=0.04)


@pytest.mark.parametrize("fans", [True, False])
def test_cloud_geodesics_are_great_circle_distances(fans, monkeypatch):
    m = make_point_cloud(sphere_points(2000))
    if not fans:  # a point in no fan: potpourri3d's point-cloud solver instead
        import softmaps.pointcloud as pc

        real = pc.local_triangles
        monkeypatch.setattr(pc, "local_triangles", lambda V: _drop_point(real(V), 0))
    solver = GeodesicSolver(m)
    assert solver.robust == fans
    c = m.V - m.V.mean(axis=0)
    r = float(np.linalg.norm(c, axis=1).mean())
    for s in (0, 777, 1500):
        d = solver.distance(s)
        cos = np.clip(c @ c[s] / (np.linalg.norm(c, axis=1) * np.linalg.norm(c[s])), -1, 1)
        exact = r * np.arccos(cos)
        assert d[s] == 0.0 and (d >= 0).all()
        assert np.abs(d - exact).mean() < 0.03 * exact.max()


def _drop_point(T, i):
    return T[~(T == i).any(axis=1)]


def test_local_triangles_are_the_fans_each_once():
    import potpourri3d as pp3d

    from softmaps.pointcloud import local_triangles

    P = sphere_points(500)
    T = local_triangles(P)
    fans = pp3d.PointCloudLocalTriangulation(P).get_local_triangulation().reshape(-1, 3)
    fans = fans[fans[:, 0] >= 0]
    # independent: a set of sorted tuples
    expected = sorted({tuple(sorted(map(int, t))) for t in fans})
    assert T.dtype == np.int64
    np.testing.assert_array_equal(T, np.array(expected))
    assert np.unique(T).size == len(P)  # on a sphere every point has a fan


def test_knn_edges_are_symmetric_and_unique():
    P = sphere_points(300)
    e = knn_edges(P, 6)
    assert (e[:, 0] < e[:, 1]).all() and len(np.unique(e, axis=0)) == len(e)
    from scipy.spatial import cKDTree

    _, nbr = cKDTree(P).query(P, 7)
    want = {tuple(sorted((i, int(j)))) for i in range(300) for j in nbr[i, 1:]}
    assert set(map(tuple, e.tolist())) == want


def test_cloud_patches_cover_every_point_and_are_connected(coarse):
    cloud = make_point_cloud(coarse[0].V, name="cloud")
    s = preprocess(cloud, 16, n_eigs=20)
    p = s.patches
    assert p.labels.shape == (cloud.n_vertices,) and set(p.labels) == set(range(16))
    np.testing.assert_array_equal(p.labels[p.centers], np.arange(16))
    assert abs(p.areas.sum() - 1.0) < 1e-12
    e = cloud.edges()
    for i in range(16):  # every cell is connected in the k-nearest-neighbour graph
        inside = np.flatnonzero(p.labels == i)
        keep = np.isin(e[:, 0], inside) & np.isin(e[:, 1], inside)
        adj = sp.coo_matrix((np.ones(keep.sum()), (e[keep, 0], e[keep, 1])),
                            shape=(cloud.n_vertices,) * 2)
        _, comp = connected_components(adj, directed=False)
        assert len(set(comp[inside])) == 1
    g = sp.coo_matrix((np.ones(p.n_edges), (p.edges[:, 0], p.edges[:, 1])), shape=(16, 16))
    assert connected_components(g, directed=False)[0] == 1
    cd = s.center_distances[:, p.centers]  # edge length: geodesic between the two centres
    np.testing.assert_allclose(p.lengths, 0.5 * (cd + cd.T)[p.edges[:, 0], p.edges[:, 1]],
                               rtol=1e-12)


# --- maps ---------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def cloud_to_mesh(coarse):
    mesh = coarse[0]
    cloud = make_point_cloud(mesh.V, name="cloud")
    sm = softmaps.soft_map(cloud, mesh, n_patches=12, n_eigs=30, progress=False)
    return cloud, mesh, sm


def test_cloud_to_its_mesh_is_a_good_map(cloud_to_mesh):
    cloud, mesh, sm = cloud_to_mesh
    assert sm.A.shape == (12, 12) and (sm.A >= 0).all() and abs(sm.A.sum() - 1) < 1e-9
    assert sm.source_n_faces == 0 and sm.target_n_faces == mesh.n_faces
    ids = np.arange(mesh.n_vertices)
    pairs = np.stack([ids, ids], axis=1)  # the cloud is the mesh's vertices, in order
    sym = mirror_map(mesh.V)  # the figure is left-right symmetric: either side is right
    rep = expected_geodesic_error(sm.A, sm.source_patches.labels, mesh, sm.target_patches,
                                  pairs, symmetric_targets=sym)
    assert rep.ratio < 0.5, rep.ratio


@pytest.mark.slow
def test_mesh_to_its_cloud_is_a_good_map(cloud_to_mesh):
    cloud, mesh, _ = cloud_to_mesh
    ids = np.arange(mesh.n_vertices)
    pairs = np.stack([ids, ids], axis=1)
    sym = mirror_map(mesh.V)
    # Evaluation on a point-cloud target: its geodesics are the cloud's heat-method distances.
    back = softmaps.soft_map(mesh, cloud, n_patches=12, n_eigs=30, progress=False)
    assert (back.A >= 0).all() and abs(back.A.sum() - 1) < 1e-9
    rep2 = expected_geodesic_error(back.A, back.source_patches.labels, cloud,
                                   back.target_patches, pairs, symmetric_targets=sym)
    assert rep2.ratio < 0.5, rep2.ratio


@pytest.mark.slow
def test_map_invariant_to_rigid_motion(coarse):
    # the figure stretched on one side: an exactly mirror-symmetric shape has two equally
    # good branches, whose split the triangulation's rounding decides (quality.md, study 6)
    m = coarse[0]
    V = m.V * np.where(m.V[:, [0]] > 0, [1.03, 1.0, 1.0], 1.0)
    mesh = make_mesh(V, m.F, name="stretched")
    assert softmaps.patches.mirror_symmetry(mesh) is None
    cloud = make_point_cloud(mesh.V, name="cloud")
    sm = softmaps.soft_map(cloud, mesh, n_patches=12, n_eigs=30, progress=False)
    R = Rotation.from_euler("xyz", [0.3, -1.1, 2.0]).as_matrix()
    moved = make_point_cloud(mesh.V @ R.T * 3.0 + [1.0, -2.0, 3.0], name="moved")
    sm2 = softmaps.soft_map(moved, mesh, n_patches=12, n_eigs=30, progress=False)
    np.testing.assert_array_equal(sm2.source_patches.centers, sm.source_patches.centers)
    assert (sm2.source_patches.labels == sm.source_patches.labels).mean() > 0.99
    # The maps agree to within the solver's tolerance: far closer than either is to uniform.
    assert np.abs(sm2.A - sm.A).sum() < 0.1 * np.abs(sm.A - 1.0 / sm.A.size).sum()


def test_figures_draw_clouds_as_points(cloud_to_mesh, tmp_path):
    from softmaps.viz import plot_panel, view_html

    cloud, mesh, sm = cloud_to_mesh
    png = plot_panel(sm, cloud, mesh, tmp_path / "p.png", separate=False, size=(400, None))
    assert png.stat().st_size > 1000
    page = view_html(sm, cloud, mesh)
    assert '"nf":0' in page and "scatter3d" in page


# --- command line -------------------------------------------------------------------------


def test_cli_maps_a_cloud_to_a_mesh(coarse, tmp_path, capsys):
    from softmaps.cli.example import write_off

    mesh = coarse[1]
    write_off(tmp_path / "m.off", mesh.V, mesh.F)
    write(tmp_path, "c.ply", ply_points(coarse[0].V, "binary_little_endian"))
    out = tmp_path / "out"
    out.mkdir()
    argv = ["map", str(tmp_path / "c.ply"), str(tmp_path / "m.off"), "-n", "8", "--n-eigs",
            "20", "-q", "-o", str(out / "m.npz"), "--html", str(out / "v.html"), "--png",
            str(out / "p.png")]
    assert main(argv) == 0
    assert sorted(p.name for p in out.iterdir()) == ["m.npz", "p.png", "v.html"]
    sm = softmaps.SoftMap.load(out / "m.npz")
    assert sm.source_n_faces == 0 and sm.source_n_vertices == coarse[0].n_vertices
    capsys.readouterr()
    assert main(["preprocess", str(tmp_path / "c.ply"), "-n", "6", "--eigs", "20"]) == 0
    assert "points" in capsys.readouterr().out


def test_cli_refuses_bad_clouds_with_exit_2(coarse, tmp_path, capsys):
    from softmaps.cli.example import write_off

    write_off(tmp_path / "m.off", coarse[1].V, coarse[1].F)
    P = sphere_points(100)
    np.savetxt(tmp_path / "flat.xyz", P * [1, 1, 0] + P[:, [2]] * [0, 0, 0])
    np.savetxt(tmp_path / "dup.xyz", np.vstack([P, P[:2]]))
    np.savetxt(tmp_path / "few.xyz", P[:10])
    np.savetxt(tmp_path / "ok.xyz", P)
    write(tmp_path, "nan.xyz", "0 0 0\nnan 1 1\n")
    np.savetxt(tmp_path / "two.xyz", np.vstack([P, P + [9.0, 0, 0]]))
    out = tmp_path / "out"
    out.mkdir()
    cases = [("flat.xyz", []), ("dup.xyz", []), ("few.xyz", []), ("nan.xyz", []),
             ("two.xyz", []), ("ok.xyz", ["--graph-neighbors", "100"]),
             ("ok.xyz", ["--neighbors", "1"])]
    for name, extra in cases:
        argv = ["map", str(tmp_path / name), str(tmp_path / "m.off"), "-n", "8", "-q",
                "-o", str(out / "m.npz"), "--html", str(out / "v.html")] + extra
        assert main(argv) == 2, name
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith("softmaps: error:"), (name, err)
        assert not list(out.iterdir()), name  # nothing written
    assert main(["map", str(tmp_path / "ok.xyz"), str(tmp_path / "m.off"), "-q", "-n", "8",
                 "-o", str(out / "m.npz"), "--graph-neighbors", "100"]) == 2
    assert "--graph-neighbors (100) must be below" in capsys.readouterr().err


@pytest.mark.slow
def test_viewer_of_a_cloud_in_a_browser(cloud_to_mesh, tmp_path):
    from pathlib import Path

    sync_api = pytest.importorskip("playwright.sync_api")
    chromium = Path("/usr/bin/chromium")
    if not chromium.exists():
        pytest.skip("/usr/bin/chromium not found")
    from softmaps.viz import write_view_html

    cloud, mesh, sm = cloud_to_mesh
    html = write_view_html(sm, cloud, mesh, tmp_path / "v.html")
    with sync_api.sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=str(chromium),
                                     args=["--no-sandbox", "--disable-gpu"])
        page = browser.new_page(viewport={"width": 1100, "height": 700})
        errors = []
        page.on("pageerror", lambda e: errors.append(str(e)))
        page.goto(html.as_uri())
        page.wait_for_selector("body[data-softmaps-ready='1']", state="attached",
                               timeout=60000)
        page.evaluate("window.softmaps.select('target', 3)")
        state = page.evaluate("window.softmapsState")
        traces = page.evaluate("document.getElementById('plot').data.map(t => "
                               "[t.type, t.marker && t.marker.color ? t.marker.color.length : 0])")
        browser.close()
    assert not errors, errors
    assert traces[0] == ["scatter3d", cloud.n_vertices] and traces[2][0] == "mesh3d"
    col = sm.A[:, 3] / sm.A[:, 3].sum()  # the backward map of target patch 3, on the cloud
    np.testing.assert_allclose(state["distribution"], col, rtol=1e-12)
    np.testing.assert_allclose(state["intensity"], col[sm.source_patches.labels], rtol=1e-6)


def test_graph_neighbors_default_is_the_sparsest_connected_graph():
    # A sphere and a small dense cluster beside it: 8 neighbours stay inside the cluster.
    rng = np.random.default_rng(1)
    cluster = 1.4 * np.array([1.0, 0, 0]) + 0.01 * rng.standard_normal((20, 3))
    P = np.vstack([sphere_points(300), cluster])
    with pytest.raises(MeshError, match="8-nearest-neighbour graph .* 2 connected components"):
        make_point_cloud(P, graph_neighbors=8)
    m = make_point_cloud(P)
    assert 8 < m.graph_neighbors <= m.n_neighbors
    e = m.edges()
    g = sp.coo_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(len(P),) * 2)
    assert connected_components(g, directed=False)[0] == 1
    e1 = knn_edges(m.V, m.graph_neighbors - 1)
    g1 = sp.coo_matrix((np.ones(len(e1)), (e1[:, 0], e1[:, 1])), shape=(len(P),) * 2)
    assert connected_components(g1, directed=False)[0] == 2  # one fewer is not enough
