"""``softmaps evaluate MAP.npz --source-gt F --target-gt F``: scores against ground truth."""
from __future__ import annotations

import argparse

from ._common import add_point_cloud_args, load_input
from .view import ALLOW_OTHER_MESH_HELP


def add_parser(sub) -> None:
    """Register the ``evaluate`` subcommand.

    Parameters
    ----------
    sub : argparse._SubParsersAction
        The subparsers of the ``softmaps`` parser.
    """
    p = sub.add_parser("evaluate", help="score a soft map against ground-truth correspondences",
                       description="Eq. (5) validation scores (E_av, E_max over the direct and "
                                   "symmetric ground truth), sharpness, and, given the meshes, "
                                   "expected geodesic error against the uniform map.")
    p.add_argument("map", help="soft map .npz")
    p.add_argument("--source-gt", required=True, help=".vts file of the source (1-based ids)")
    p.add_argument("--target-gt", required=True, help=".vts file of the target, line-aligned")
    p.add_argument("--symmetric-gt", help=".vts of the target's left-right symmetric ground truth")
    p.add_argument("--source", help="source mesh (for geodesic measures)")
    p.add_argument("--target", help="target mesh (for geodesic measures)")
    p.add_argument("--keep-largest", action="store_true",
                   help="keep the largest component of each mesh (as 'softmaps map' did)")
    p.add_argument("--allow-other-mesh", action="store_true", help=ALLOW_OTHER_MESH_HELP)
    add_point_cloud_args(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Print the scores of the map against the ground truth.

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
        One mesh given without the other.
    MapFileError
        The map cannot be read, or was not computed on the meshes given.
    MeshError, GroundTruthError
        A mesh or a ground-truth file cannot be read.
    """
    from ..errors import ParameterError
    from ..evaluate import (expected_geodesic_error, gt_pairs, read_vts, scaled_sharpness,
                            sharpness_ratio, to_mesh_indices, validation_scores)
    from ..softmap import SoftMap
    from ..viz._common import check_map_matches

    sm = SoftMap.load(args.map)
    n1, n2 = sm.source_n_vertices, sm.target_n_vertices
    src = tgt = None
    if bool(args.source) != bool(args.target):
        raise ParameterError("give both --source and --target meshes, or neither")
    if args.source:
        src = load_input(args.source, args, keep_largest=args.keep_largest)
        tgt = load_input(args.target, args, keep_largest=args.keep_largest)
        check_map_matches(sm, src, tgt, args.source, args.target,
                          allow_other_mesh=args.allow_other_mesh)
    # Ground-truth ids refer to the files' vertices; check them against the original counts.
    n1_file = n1 if src is None else int(src.original_index.max()) + 1
    n2_file = n2 if tgt is None else int(tgt.original_index.max()) + 1
    xs = read_vts(args.source_gt, n1_file)
    direct = gt_pairs(xs, read_vts(args.target_gt, n2_file))
    maps = [direct]
    if args.symmetric_gt:
        maps.append(gt_pairs(xs, read_vts(args.symmetric_gt, n2_file)))
    if src is not None:
        maps = [to_mesh_indices(p, src, tgt) for p in maps]
    sl, tl = sm.source_patches.labels, sm.target_patches.labels
    v = validation_scores(sm.A, sl, tl, maps)
    print(f"validation (Eq. 5)  E_av {v.E_av:.3f}   E_max {v.E_max:.3f}   "
          f"(uniform map: 1.000)")
    print(f"sharpness           E_S scaled {scaled_sharpness(sm.A):.4f}   "
          f"{sharpness_ratio(sm.A):.2f} x uniform")
    if src is not None:
        rep = expected_geodesic_error(sm.A, sl, tgt, sm.target_patches, maps[0])
        print(f"expected geodesic error  {rep.error:.4f}   uniform {rep.uniform_error:.4f}   "
              f"ratio {rep.ratio:.3f}   mass within 0.05/0.1: "
              f"{rep.mass_within[0.05]:.3f}/{rep.mass_within[0.1]:.3f}")
        if len(maps) > 1:
            rs = expected_geodesic_error(sm.A, sl, tgt, sm.target_patches, maps[0],
                                         symmetric_targets=maps[1][:, 1])
            print(f"symmetry-aware           {rs.error:.4f}   uniform {rs.uniform_error:.4f}   "
                  f"ratio {rs.ratio:.3f}   mass within 0.05/0.1: "
                  f"{rs.mass_within[0.05]:.3f}/{rs.mass_within[0.1]:.3f}")
    return 0
