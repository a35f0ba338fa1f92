"""Options shared by several subcommands, and the :class:`~softmaps.params.MapParams` they make.

Option names follow the library's keywords (``--n-eigs`` for ``n_eigs``, ``--phi-mode`` for
``phi_mode``...); each option's ``dest`` is the keyword itself, so :func:`map_params` can pass
them on. Values are checked by :class:`~softmaps.params.MapParams`, not by argparse, so that a
bad value is reported in one line like every other error of the package.
"""
from __future__ import annotations

import argparse
import contextlib
import dataclasses
import os
import re
from typing import Iterator

from ..descriptors import DESCRIPTORS, PHI_MODES
from ..errors import OutputError, ParameterError
from ..params import (AUTO_PARTIAL_REFINE, AUTO_REFINE, DEFAULT_GEODESIC_WEIGHT,
                      DEFAULT_LAMBDA_SCALE, DEFAULT_PATCHES, DEFAULT_PHI_MODE,
                      DEFAULT_REFINE_METHOD,
                      DEFAULT_REFINE_WEIGHT, MAX_BETA, MAX_N_DESCRIPTOR, MAX_REFINE,
                      REFINE_METHODS, MapParams)
from ..solvers import SOLVERS

_FIELDS = tuple(f.name for f in dataclasses.fields(MapParams))
_DEFAULTS = MapParams()
#: The option of each parameter whose name differs from it (``lambda``: the name
#: MapParams' check gives ``lam``).
OPTIONS = dict(n_threads="--threads", n_patches="-n/--patches", n_eigs="--n-eigs",
               phi_mode="--phi-mode", lambda_scale="--lambda-scale", lam="--lambda",
               time_limit="--time-limit", garbage_factor="--garbage-factor",
               n_descriptor="--n-descriptor", keep_largest="--keep-largest", beta="--beta",
               seed="--seed", refine="--refine", refine_method="--refine-method",
               refine_weight="--refine-weight", geodesic_weight="--geodesic-weight",
               partial="--partial", partial_area="--partial-area")
OPTIONS["lambda"] = OPTIONS["lam"]


@contextlib.contextmanager
def options_named(options: dict[str, str] = OPTIONS) -> Iterator[None]:
    """Reword a :class:`ParameterError` raised inside to name the option, not the keyword.

    A message that starts with a parameter's name (``"n_threads must be ..."``) or with
    ``"unknown <name>"`` names its option instead (``"--threads must be ..."``).

    Parameters
    ----------
    options : dict
        Option of each keyword.

    Raises
    ------
    ParameterError
        The reworded error.
    """
    try:
        yield
    except ParameterError as exc:
        names = "|".join(sorted(map(re.escape, options), key=len, reverse=True))
        match = re.match(rf"(unknown )?({names})\b", str(exc))
        if match is None:
            raise
        text = str(exc)
        raise ParameterError(text[:match.start(2)] + options[match.group(2)]
                             + text[match.end(2):]) from None


def add_preprocess_args(p: argparse.ArgumentParser, *, patches: bool = True) -> None:
    """Options of the preprocessing: patches, seed, eigenpairs, descriptor, Phi.

    Parameters
    ----------
    p : argparse.ArgumentParser
        The subcommand's parser.
    patches : bool
        Include ``-n/--patches`` (a subcommand may define its own).
    """
    if patches:
        p.add_argument("-n", "--patches", dest="n_patches", type=int, default=None, metavar="N",
                       help="patches per surface (default: "
                            + ", ".join(f"{n} with {s}" for s, n in DEFAULT_PATCHES.items())
                            + ")")
    p.add_argument("--seed", type=int, default=_DEFAULTS.seed,
                   help="seed of the farthest-point sampling, >= 0 (0)")
    p.add_argument("--n-eigs", "--eigs", dest="n_eigs", type=int, default=_DEFAULTS.n_eigs,
                   metavar="K", help=f"Laplace-Beltrami eigenpairs ({_DEFAULTS.n_eigs})")
    p.add_argument("--descriptor", default=None, metavar="|".join(DESCRIPTORS),
                   help=f"point descriptor (default {_DEFAULTS.descriptor})")
    p.add_argument("--n-descriptor", type=int, default=_DEFAULTS.n_descriptor, metavar="D",
                   help=f"descriptor size: WKS energies or HKS times, 2 to {MAX_N_DESCRIPTOR} "
                        f"({_DEFAULTS.n_descriptor})")
    p.add_argument("--phi-mode", "--phi", dest="phi_mode", default=None,
                   metavar="|".join(PHI_MODES),
                   help="descriptor distance: the paper's mean L1 difference (mean) or the "
                        f"energy distance (energy); default {DEFAULT_PHI_MODE}")
    p.add_argument("--keep-largest", action="store_true",
                   help="keep the largest connected component of a multi-component mesh")


def add_point_cloud_args(p: argparse.ArgumentParser) -> None:
    """``--neighbors`` and ``--graph-neighbors``: the neighbour counts of point-cloud input.

    Parameters
    ----------
    p : argparse.ArgumentParser
        The subcommand's parser.
    """
    from ..pointcloud import DEFAULT_GRAPH_NEIGHBORS, DEFAULT_N_NEIGHBORS

    p.add_argument("--neighbors", dest="n_neighbors", type=int, default=DEFAULT_N_NEIGHBORS,
                   metavar="K", help="point clouds: neighbours per point of the point-cloud "
                                     f"Laplacian ({DEFAULT_N_NEIGHBORS}); meshes ignore it")
    p.add_argument("--graph-neighbors", type=int, default=None, metavar="K",
                   help="point clouds: k of the k-nearest-neighbour graph that joins patches "
                        f"(default: the smallest from {DEFAULT_GRAPH_NEIGHBORS} up to "
                        "--neighbors that connects it); meshes ignore it")


def load_input(path: str, args: argparse.Namespace, keep_largest: bool = False):
    """Load a mesh or point-cloud file with the point-cloud options of ``args``.

    Parameters
    ----------
    path : str
        The file (:func:`softmaps.mesh.load_mesh`).
    args : argparse.Namespace
        Parsed options; ``n_neighbors`` and ``graph_neighbors`` where
        :func:`add_point_cloud_args` added them.
    keep_largest : bool
        Keep the largest connected component.

    Returns
    -------
    Mesh
    """
    from ..mesh import load_mesh
    from ..pointcloud import DEFAULT_N_NEIGHBORS
    from ..validate import check_int

    with options_named(dict(n_neighbors="--neighbors", graph_neighbors="--graph-neighbors")):
        # the counts are checked before the file is read; their bound, the point count, after
        k = check_int("n_neighbors", getattr(args, "n_neighbors", DEFAULT_N_NEIGHBORS), 2)
        kg = getattr(args, "graph_neighbors", None)
        kg = None if kg is None else check_int("graph_neighbors", kg, 1)
        return load_mesh(path, keep_largest=keep_largest, n_neighbors=k, graph_neighbors=kg)


def add_program_args(p: argparse.ArgumentParser, *, choose_lambda: bool = True) -> None:
    """Options of the program and its solver: lambda, beta, garbage factor, solver, limit.

    Parameters
    ----------
    p : argparse.ArgumentParser
        The subcommand's parser.
    choose_lambda : bool
        Include ``--lambda``, ``--auto``, ``--lambda-scale`` and ``--paper``.
    """
    if choose_lambda:
        g = p.add_mutually_exclusive_group()
        g.add_argument("--lambda", dest="lam", type=float, default=None, metavar="L",
                       help="fixed continuity weight, finite and >= 0")
        g.add_argument("--auto", action="store_true",
                       help="the automatic program's map: lambda = lambda* (Appendix A), the "
                            "same as --lambda-scale 1")
        p.add_argument("--lambda-scale", type=float, default=None, metavar="S",
                       help=f"without --lambda: solve at S x lambda*, 0 < S <= 1 (default "
                            f"{DEFAULT_LAMBDA_SCALE:g}; 1 = the automatic program's map)")
        p.add_argument("--paper", action="store_true",
                       help="the paper's recipe: lambda = lambda*, Phi = mean L1 WKS "
                            "difference (--lambda-scale 1 --phi-mode mean --descriptor wks)")
    p.add_argument("--beta", type=float, default=_DEFAULTS.beta, metavar="B",
                   help=f"relative sharpness tie-breaker, 0 <= B <= {MAX_BETA:g} (default "
                        f"{_DEFAULTS.beta:g}); larger B spreads the map: at 0.1 over several "
                        f"patches, near {MAX_BETA:g} it is close to uniform")
    p.add_argument("--garbage-factor", type=float, default=_DEFAULTS.garbage_factor,
                   help="garbage cost as a multiple of the longest patch edge "
                        f"({_DEFAULTS.garbage_factor:g})")
    p.add_argument("--solver", default=_DEFAULTS.solver, metavar="NAME",
                   help=f"solver backend: {', '.join(SOLVERS)} (default {_DEFAULTS.solver}; "
                        "highs is the exact reference)")
    p.add_argument("--time-limit", type=float, default=_DEFAULTS.time_limit, metavar="S",
                   help=f"solver time limit in seconds, finite and > 0 "
                        f"({_DEFAULTS.time_limit:g})")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress display")


def add_threads_arg(p: argparse.ArgumentParser) -> None:
    """``--threads`` / ``--n-threads``: threads of the fast solver (and of a refinement round).

    Parameters
    ----------
    p : argparse.ArgumentParser
        The subcommand's parser.
    """
    p.add_argument("--threads", "--n-threads", dest="n_threads", type=int, default=None,
                   metavar="N",
                   help="threads of the fast solver and of the refinement round's "
                        "independent pieces (default: as many as they can use)")


def check_distinct_paths(outputs: dict[str, str | None],
                         inputs: dict[str, str | None] | None = None) -> None:
    """Refuse an output that is the same file as another output or as an input.

    Paths are compared after resolving symbolic links and ``..``, and by device and inode
    where both files exist (hard links), so that no output can overwrite another or an input.

    Parameters
    ----------
    outputs : dict
        Path of each output by the option that names it (None: not asked for).
    inputs : dict, optional
        Path of each input by its option or argument name.

    Raises
    ------
    OutputError
        Two of the paths are the same file.
    """
    seen: list[tuple[str, str, str]] = []  # (name, path as given, resolved path)
    for role, paths in (("input", inputs or {}), ("output", outputs)):
        for name, path in paths.items():
            if path is None:
                continue
            real = os.path.realpath(path)
            for other, other_path, other_real in seen:
                same = real == other_real
                if not same and os.path.exists(real) and os.path.exists(other_real):
                    same = os.path.samefile(real, other_real)
                if same and role == "output":
                    raise OutputError(f"{name} would overwrite {other} ({other_path}); give "
                                      "it another file name")
            seen.append((name, path, real))


def add_refine_args(p: argparse.ArgumentParser, *, partial: bool = True) -> None:
    """``--geodesic-weight`` and the refinement options, checked by MapParams.

    Parameters
    ----------
    p : argparse.ArgumentParser
        The subcommand's parser.
    partial : bool, default True
        Whether the subcommand maps partial shapes (its ``--refine`` help says so).
    """
    p.add_argument("--geodesic-weight", type=float, default=None, metavar="W",
                   help="weight of the geodesic-distribution distance in --phi-mode "
                        "mean+geodesic or energy+geodesic, >= 0 (default "
                        f"{DEFAULT_GEODESIC_WEIGHT:g})")
    p.add_argument("--refine", type=_whole, default=None, metavar="K",
                   help="refinement rounds, 0 <= K <= %d: each solves the program again with "
                        "Phi plus a distance derived from the map itself (default: %d at a "
                        "lambda that follows lambda*%s, 0 with --lambda)"
                        % (MAX_REFINE, AUTO_REFINE,
                           f"; {AUTO_PARTIAL_REFINE} for a --partial map" if partial else ""))
    p.add_argument("--refine-method", default=None, metavar="|".join(REFINE_METHODS),
                   help=f"how a refinement round derives its Phi (default "
                        f"{DEFAULT_REFINE_METHOD}%s)"
                        % ("; a --partial map's first round is always a consistency round"
                           if partial else ""))
    p.add_argument("--refine-weight", type=float, default=None, metavar="W",
                   help="weight of the refinement's distance against Phi, >= 0 (default "
                        f"{DEFAULT_REFINE_WEIGHT:g}; a spectral round scales it by "
                        "softmaps.refine.SPECTRAL_WEIGHT_FACTOR)")


def _whole(text: str):
    """An option's text as an int where it is one; else the text itself, which MapParams
    refuses in one line (argparse would print its usage instead)."""
    try:
        return int(text)
    except ValueError:
        return text


def map_params(args: argparse.Namespace) -> MapParams:
    """The :class:`~softmaps.params.MapParams` of the parsed options.

    ``--paper`` applies :meth:`MapParams.paper`, ``--auto`` sets ``lambda_scale = 1``; options
    left out keep the library's defaults.

    Parameters
    ----------
    args : argparse.Namespace
        Options added by the functions of this module (any subset).

    Returns
    -------
    MapParams

    Raises
    ------
    ParameterError
        A bad value (naming its option), or options that contradict each other.
    """
    given = {k: getattr(args, k) for k in _FIELDS if getattr(args, k, None) is not None}
    if hasattr(args, "n_threads"):  # None is a value here: as many threads as useful
        given["n_threads"] = args.n_threads
    auto, paper = getattr(args, "auto", False), getattr(args, "paper", False)
    if "lam" in given and ("lambda_scale" in given or paper):
        raise ParameterError("--lambda fixes lambda; it cannot be combined with "
                             "--lambda-scale or --paper")
    if auto:
        if given.get("lambda_scale", 1.0) != 1.0:
            raise ParameterError("--auto is lambda = lambda*; it cannot be combined with "
                                 "--lambda-scale other than 1")
        given["lambda_scale"] = 1.0
    with options_named():
        return MapParams.paper(**given) if paper else MapParams(**given)
