"""``softmaps map SOURCE TARGET``: compute a soft map and save it as ``.npz``."""
from __future__ import annotations

from ._common import add_preprocess_args, add_program_args


def add_parser(sub) -> None:
    p = sub.add_parser("map", help="compute the soft map between two meshes",
                       description="Compute the soft map from SOURCE to TARGET (rows = source "
                                   "patches) and save it as a .npz file.")
    p.add_argument("source", help="source mesh (OFF, OBJ, PLY or STL)")
    p.add_argument("target", help="target mesh")
    p.add_argument("-o", "--output", default="softmap.npz", help="output .npz (softmap.npz)")
    add_preprocess_args(p)
    add_program_args(p)
    p.set_defaults(func=run)


def run(args) -> int:
    from ..softmap import soft_map

    m = soft_map(args.source, args.target, args.patches, lam=args.lam, beta=args.beta,
                 solver=args.solver, seed=args.seed, garbage_factor=args.garbage_factor,
                 n_eigs=args.eigs, descriptor=args.descriptor, phi_mode=args.phi_mode,
                 keep_largest=args.keep_largest,
                 time_limit=args.time_limit, progress=not args.quiet, output=args.output)
    print(m.summary())
    print(f"wrote {args.output}")
    return 0
