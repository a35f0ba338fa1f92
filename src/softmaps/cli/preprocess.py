"""``softmaps preprocess MESH``: validate a mesh and report its patches (a dry run)."""
from __future__ import annotations

import argparse

from ._common import add_point_cloud_args, add_preprocess_args, load_input, map_params


def add_parser(sub) -> None:
    """Register the ``preprocess`` subcommand.

    Parameters
    ----------
    sub : argparse._SubParsersAction
        The subparsers of the ``softmaps`` parser.
    """
    p = sub.add_parser("preprocess", help="validate a mesh and report spectrum and patches",
                       description="Load and validate MESH, compute its spectrum, descriptor "
                                   "and patches, and print a summary.")
    p.add_argument("mesh", help="mesh file (OFF, OBJ, PLY or STL) or point cloud (XYZ, NPY, or "
                                "a face-less PLY/OBJ/OFF)")
    add_preprocess_args(p)
    add_point_cloud_args(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Preprocess the mesh and print its summary.

    Parameters
    ----------
    args : argparse.Namespace
        The parsed options.

    Returns
    -------
    int
        Exit code: 0.

    Raises
    ------
    ParameterError
        The descriptor has non-finite values (too many descriptor values for the eigenpairs).
    """
    import numpy as np

    from ..errors import ParameterError
    from ..preprocess import preprocess

    params = map_params(args)
    mesh = load_input(args.mesh, args, keep_largest=params.keep_largest)
    s = preprocess(mesh, params.resolved_patches(), **params.preprocess_options())
    if not np.isfinite(s.descriptor).all():
        raise ParameterError(
            f"the {params.descriptor} descriptor of {s.mesh.name} has non-finite values with "
            f"--n-descriptor {params.n_descriptor} and --n-eigs {params.n_eigs}; give fewer "
            "descriptor values or more eigenpairs")
    p = s.patches
    if s.mesh.is_point_cloud:
        print(f"points      {s.mesh.name}: {s.mesh.n_vertices} points, no faces (rescaled by "
              f"{s.mesh.scale:.4g} to unit total mass; {s.mesh.n_neighbors} Laplacian and "
              f"{s.mesh.graph_neighbors} graph neighbours)")
    else:
        print(f"mesh        {s.mesh.name}: {s.mesh.n_vertices} vertices, {s.mesh.n_faces} faces "
              f"(rescaled by {s.mesh.scale:.4g} to unit area)")
    print(f"spectrum    {len(s.spectrum.evals)} eigenvalues up to {s.spectrum.evals[-1]:.4g}")
    print(f"patches     {p.n_patches}, {p.n_edges} adjacencies, area {p.areas.min():.4g}.."
          f"{p.areas.max():.4g}, edge length {p.lengths.min():.4g}..{p.lengths.max():.4g}")
    print("times       " + ", ".join(f"{k} {v:.2f} s" for k, v in s.timings.items()))
    return 0
