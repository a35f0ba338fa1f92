"""Keys of a collection store: what each stored result depends on, as SHA-256 digests.

A cached shape's key hashes its input (the file's bytes and suffix, or a mesh's arrays), the
preprocessing parameters and the shape format; a map's key hashes its two shapes' keys, the
program parameters and the store format. A stored file whose key differs from the one the
current inputs give is stale: it is recomputed, never reused.

The parameter dictionaries hashed here are also the ``params`` of a store's ``store.json``;
their contents (names, types, values) are part of the store format.
"""
from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np

from .._memo import arrays_sha256

__all__ = ["STORE_FORMAT", "SHAPE_FORMAT", "BASES_FORMAT", "digest", "bytes_sha256",
           "mesh_sha256", "arrays_sha256", "map_checksum", "cache_params", "program_params",
           "shape_key", "pair_key", "maps_digest"]

#: Version of the store layout and of its map keys; a store of another format is refused.
STORE_FORMAT = "softmaps.collection/1"
#: Version of a cached shape file and of its key.
SHAPE_FORMAT = "softmaps.collection.shape/1"
#: Version of the collection-bases file.
BASES_FORMAT = "softmaps.collection.bases/1"


def digest(obj) -> str:
    """SHA-256 of a JSON-serialisable object.

    Parameters
    ----------
    obj : object
        Serialised with sorted keys (``str`` for values JSON does not know).

    Returns
    -------
    str
        64 hexadecimal digits.
    """
    return hashlib.sha256(json.dumps(obj, sort_keys=True, default=str).encode()).hexdigest()


def bytes_sha256(data: bytes) -> str:
    """SHA-256 of bytes.

    Parameters
    ----------
    data : bytes

    Returns
    -------
    str
        64 hexadecimal digits.
    """
    return hashlib.sha256(data).hexdigest()


def mesh_sha256(mesh) -> str:
    """SHA-256 of a mesh's arrays (its identity when it is given as an object, not a file).

    Parameters
    ----------
    mesh : Mesh
        Its ``V`` ``(n, 3) float64`` and ``F`` ``(m, 3)`` (hashed as int64), in that order.

    Returns
    -------
    str
    """
    return bytes_sha256(np.ascontiguousarray(mesh.V).tobytes()
                        + np.ascontiguousarray(mesh.F, dtype=np.int64).tobytes())


def map_checksum(sm) -> str:
    """Content checksum of a soft map: what a stored map's file must still hold.

    Parameters
    ----------
    sm : SoftMap
        Its ``A`` ``(N1, N2)`` (as float64), ``lambda_``, and both sides' patch ``labels``
        ``(n,)`` and ``centers`` ``(N,)`` (as int64) are hashed.

    Returns
    -------
    str
    """
    arrays = dict(A=np.asarray(sm.A, dtype=np.float64), lambda_=np.float64(sm.lambda_))
    for side, p in (("source", sm.source_patches), ("target", sm.target_patches)):
        arrays[f"{side}_labels"] = np.asarray(p.labels, dtype=np.int64)
        arrays[f"{side}_centers"] = np.asarray(p.centers, dtype=np.int64)
    return arrays_sha256(arrays)


def cache_params(params) -> tuple[dict, dict]:
    """The preprocessing and program parameters a stored result depends on.

    Parameters
    ----------
    params : MapParams
        The collection's parameters. ``time_limit`` and ``n_threads`` are left out: they
        bound how long a solve may take, not the optimum it converges to.

    Returns
    -------
    pre : dict
        :meth:`MapParams.preprocess_key <softmaps.params.MapParams.preprocess_key>`:
        ``n_patches``, ``n_eigs``, ``descriptor``, ``seed``, ``keep_largest`` (and
        ``n_descriptor`` when it is not the default).
    prog : dict
        :meth:`MapParams.program_key <softmaps.params.MapParams.program_key>`: ``lam``,
        ``lambda_scale`` (None when ``lam`` is given), ``beta``, ``garbage_factor``,
        ``phi_mode``, ``solver``.
    """
    return params.preprocess_key(), params.program_key()


def program_params(params: dict) -> dict:
    """The program part of a store's ``params`` (missing entries as None).

    Parameters
    ----------
    params : dict
        ``params`` of a ``store.json``.

    Returns
    -------
    dict
        The keys of :func:`cache_params`' ``prog``.
    """
    from ..params import program_key_of

    return program_key_of(params)


def shape_key(input_sha256: str, source: str, pre: dict) -> str:
    """Key of a cached shape.

    Parameters
    ----------
    input_sha256 : str
        Hash of the input file's bytes (or of the mesh's arrays).
    source : str
        The input's path (only its suffix counts: it selects the reader), or ``"<mesh>"``.
    pre : dict
        Preprocessing parameters (see :func:`cache_params`).

    Returns
    -------
    str
    """
    ext = Path(source).suffix.lower() if source != "<mesh>" else "<mesh>"
    return digest(dict(format=SHAPE_FORMAT, input=input_sha256, ext=ext, params=pre))


def pair_key(source_key: str, target_key: str, prog: dict) -> str:
    """Key of a stored map.

    Parameters
    ----------
    source_key, target_key : str
        Keys of the two cached shapes (see :func:`shape_key`).
    prog : dict
        Program parameters (see :func:`cache_params`).

    Returns
    -------
    str
    """
    return digest(dict(format=STORE_FORMAT, source=source_key, target=target_key, params=prog))


def maps_digest(maps) -> str:
    """Digest of a set of pairs (which maps a ``bases.npz`` was computed from).

    Parameters
    ----------
    maps : iterable of (str, str)

    Returns
    -------
    str
    """
    return digest(sorted(f"{s}/{t}" for s, t in maps))
