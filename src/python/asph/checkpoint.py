"""Checkpoints of `asph run` (docs/restart.md): the same file as the standalone program's
(src/fortran/asph_checkpoint_io.f90), written with h5py.

The engine says what the run state is: `api_ckpt_collect` hands over every field of
asph_checkpoint's run_state_fields (the one list of it), in its order, and the checksum
is the engine's own (`api_checksum`), so a file written here verifies there and back.
Rank 0 writes; every rank hands over and takes back its own fields.
"""
from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from . import AsphError, SceneError

#: Scene keys a restart may change (the rest must equal the checkpoint's scene).
SAFE_KEYS = {("time", "t_end"), ("time", "outputs"), ("output", "checkpoint_every"),
             ("output", "checkpoint_steps"), ("output", "checkpoint_at_outputs"), ("output", "figure")}
#: The exit code of a run stopped by SIGTERM/SIGINT after its checkpoint (EX_TEMPFAIL).
STOPPED = 75
CK_GAS, CK_DM = 1, 2


class CheckpointError(AsphError):
    """A checkpoint is missing, corrupt or of another format (exit code 6)."""


@dataclass
class Field:
    name: str
    kind: int
    ncomp: int
    found: bool
    values: np.ndarray


def paths(out: Path, prefix: str) -> tuple[Path, Path]:
    """The newest checkpoint and the previous generation."""
    return out / f"{prefix}_checkpoint.h5", out / f"{prefix}_checkpoint_prev.h5"


class Checksum:
    """Fletcher-64 of asph_checkpoint (the engine computes it)."""

    def __init__(self, api: Any) -> None:
        self.api = api
        self.c = np.zeros(2, dtype=np.int64)

    def ints(self, words: Any) -> None:
        words = np.ascontiguousarray(np.asarray(words).ravel(), dtype=np.int64)
        if words.size:
            self.api.api_checksum(self.c, words)

    def reals(self, values: np.ndarray) -> None:
        self.ints(np.ascontiguousarray(values, dtype=np.float64).view(np.int64))

    def text(self, text: bytes) -> None:
        self.ints(np.frombuffer(text, dtype=np.uint8).astype(np.int64))


def collect(api: Any) -> list[Field]:
    """This rank's run state, field by field, in run_state_fields' order."""
    fields = []
    for k in range(1, int(api.api_ckpt_collect()) + 1):
        name, kind, ncomp, is_int, found, n = api.api_ckpt_info(k)
        name = bytes(name).decode().strip() if not isinstance(name, str) else name.strip()
        if n > 0:
            values = np.array(api.api_ckpt_ints(k, n) if is_int else api.api_ckpt_reals(k, n))
        else:
            values = np.zeros(0, dtype=np.int64 if is_int else np.float64)
        fields.append(Field(name, int(kind), int(ncomp), bool(found), values))
    return fields


def _fsync(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def write(run: Any, out: Path, next_output: int) -> Path:
    """Write the checkpoint of the run (collective; rank 0 writes): the snapshot, then
    /Checkpoint; through <name>.new, fsync'd, the previous generation kept."""
    import h5py

    from . import __version__
    from .driver import git_revision
    api = run.sim.ext.asph_checkpoint_api
    comm = run.comm
    fields = collect(api)
    everyone = comm.gather(fields, root=0)
    data = run._datasets(run.sim.gas(), run.sim.dm())     # collective gathers
    code = run._code()
    newest, previous = paths(out, run.scene["output"]["snapshot_prefix"])
    if run.rank == 0:
        new = newest.with_name(newest.name + ".new")
        run._write(new, t=run.sim.time, code=code, **data)
        scene_text = run.scene.to_text().encode()
        nranks = comm.Get_size()
        fmt = int(api.api_ckpt_format())
        with h5py.File(new, "a") as f:
            g = f.create_group("Checkpoint")
            for key, value in (("FormatVersion", np.int32(fmt)), ("CodeVersion", __version__),
                               ("GitRevision", git_revision()), ("NRanks", np.int32(nranks)),
                               ("NextOutput", np.int32(next_output)), ("Step", np.int64(run.sim.steps)),
                               ("Time", float(run.sim.time))):
                g.attrs[key] = value
            checksum = Checksum(api)
            checksum.ints([fmt, nranks, next_output])
            checksum.text(scene_text)
            g["SceneText"] = np.frombuffer(scene_text, dtype=np.uint8).astype(np.int64)
            for r in range(nranks):
                group = g.create_group(f"Rank_{r:04d}")
                for sub in ("state", "gas", "dm", "pairs", "halo"):
                    group.create_group(sub)
            for j, first in enumerate(everyone[0]):
                for r in range(nranks):
                    fld = everyone[r][j]
                    checksum.text(first.name.encode())
                    checksum.ints([fld.values.size if fld.found else -1])
                    if not fld.found:
                        continue
                    if fld.values.dtype.kind == "f":
                        checksum.reals(fld.values)
                    else:
                        checksum.ints(fld.values)
                    g[f"Rank_{r:04d}/{first.name}"] = fld.values
            g.attrs["Checksum"] = checksum.c
        _fsync(new)
        if newest.exists():
            os.replace(newest, previous)
        os.replace(new, newest)
        _fsync(out)
    comm.Barrier()
    return newest


def _verify(api: Any, path: Path, names: list[str]) -> str:
    """'' if the checkpoint at path is complete, intact and of this format; else why not."""
    import h5py
    try:
        f = h5py.File(path, "r")
    except OSError:
        return f"checkpoint '{path}' is not a readable HDF5 file (truncated or corrupt)"
    try:
        with f:
            g = f["Checkpoint"]
            fmt = int(api.api_ckpt_format())
            if int(g.attrs["FormatVersion"]) != fmt:
                return (f"checkpoint '{path}' has format version {int(g.attrs['FormatVersion'])}; "
                        f"this code reads version {fmt} only")
            nold = int(g.attrs["NRanks"])
            checksum = Checksum(api)
            checksum.ints([fmt, nold, int(g.attrs["NextOutput"])])
            checksum.text(g["SceneText"][()].astype(np.uint8).tobytes())
            for name in names:
                for r in range(nold):
                    checksum.text(name.encode())
                    key = f"Rank_{r:04d}/{name}"
                    if key not in g:
                        checksum.ints([-1])
                        continue
                    values = g[key][()]
                    checksum.ints([values.size])
                    if values.dtype.kind == "f":
                        checksum.reals(values)
                    else:
                        checksum.ints(values)
            if not np.array_equal(checksum.c, np.asarray(g.attrs["Checksum"], dtype=np.int64)):
                return f"checkpoint '{path}' is corrupt: its checksum does not match its content"
    except (OSError, KeyError, ValueError) as exc:
        return f"checkpoint '{path}' is incomplete or corrupt ({exc})"
    return ""


def scene_changes(old_text: str, scene: Any) -> list[str]:
    """The keys (group.key) in which the scene differs from the checkpoint's, outside
    SAFE_KEYS."""
    from .scene import Scene
    old = Scene.from_text(old_text)
    changed = []
    for group in sorted(set(old.values) | set(scene.values)):
        a, b = old.values.get(group, {}), scene.values.get(group, {})
        for key in sorted(set(a) | set(b)):
            if (group, key) not in SAFE_KEYS and a.get(key) != b.get(key):
                changed.append(f"{group}.{key}")
    return changed


def restore(sim: Any, out: Path, scene: Any, fallback: bool, comm: Any) -> tuple[int, Path]:
    """Read the newest good checkpoint of `out` into the engine (collective) and resume;
    returns its next output (1-based) and its path.  A changed scene is refused."""
    import h5py
    api = sim.ext.asph_checkpoint_api
    fields = collect(api)                  # the names and kinds, in order (nothing loaded yet)
    names = [f.name for f in fields]
    chosen, problem = None, ""
    if comm.Get_rank() == 0:
        newest, previous = paths(out, scene["output"]["snapshot_prefix"])
        for candidate in (newest, previous):
            if not candidate.exists():
                continue
            why = _verify(api, candidate, names)
            if not why:
                chosen = candidate
                break
            problem = problem or why
            if not fallback:
                break
        if chosen is None:
            if not problem:
                problem = f"!no checkpoint in '{out}' (looked for '{newest}')"
            elif fallback:
                problem += ", and no previous checkpoint is good"
            else:
                problem += f" (--restart-fallback uses the previous checkpoint, {previous}, if it is good)"
        elif problem:
            print(f"asph: warning: {problem}; restarting from the previous checkpoint '{chosen}'")
        if chosen is not None:
            with h5py.File(chosen, "r") as f:
                old_text = f["Checkpoint/SceneText"][()].astype(np.uint8).tobytes().decode()
            changed = scene_changes(old_text, scene)
            if changed:
                problem = ("@the scene differs from the checkpoint's in " + ", ".join(changed)
                           + " (a restart may change only t_end, outputs, figure and the checkpoint cadence)")
    chosen, problem = comm.bcast((chosen, problem), root=0)
    if problem.startswith("!"):
        raise SceneError(problem[1:])
    if problem.startswith("@"):
        raise SceneError(problem[1:])
    if chosen is None:
        raise CheckpointError(problem)
    kinds = {f.name: (f.kind, f.ncomp) for f in fields}
    me, nranks = comm.Get_rank(), comm.Get_size()
    with h5py.File(chosen, "r") as f:
        g = f["Checkpoint"]
        nold = int(g.attrs["NRanks"])
        next_output = int(g.attrs["NextOutput"])
        same = nold == nranks
        counts = [g[f"Rank_{r:04d}/state/ints"][()] for r in range(nold)]
        api.api_ckpt_begin_restore()
        for name in names:
            kind, ncomp = kinds[name]
            if same:
                parts = [g[f"Rank_{me:04d}/{name}"][()]] if f"Rank_{me:04d}/{name}" in g else []
            elif name.startswith("state/"):
                parts = [g[f"Rank_0000/{name}"][()]]
            elif kind in (CK_GAS, CK_DM):       # every old rank's own particles (not its halo)
                own = [int(c[0] if kind == CK_GAS else c[2]) for c in counts]
                parts = [g[f"Rank_{r:04d}/{name}"][()][: own[r] * ncomp] for r in range(nold)
                         if f"Rank_{r:04d}/{name}" in g]
            else:                               # pairs and halo: rebuilt at the next step
                parts = []
            if not parts:
                continue
            values = np.concatenate(parts)
            if values.dtype.kind == "f":
                api.api_ckpt_put_reals(name, np.ascontiguousarray(values, dtype=np.float64))
            else:
                api.api_ckpt_put_ints(name, np.ascontiguousarray(values, dtype=np.int64))
    sim._raise(api.api_ckpt_restore(1 if same else 0), f"restarting from {chosen}")
    return next_output, chosen
