"""A C compiler's front that keeps what it compiles: CasADi's own JIT (:func:`softctl._jit.options`:
the plants' steps, and the derivatives of the calibration's step that IPOPT asks for) calls it
as its compiler, so a later process loads each object instead of compiling it again.

Run as a script, not imported (it is named by path, with Python's isolated mode, so it starts in
tens of milliseconds and imports nothing of softctl's)::

    python -I _object_cache.py FOLDER SALT COMPILER ARG...

- A call with ``-c SOURCE -o OBJECT`` (how CasADi's shell compiler compiles) looks for
  ``FOLDER/<key>.o``, where the key is the SHA-256 of ``SALT`` (the caller's: the compiler's path
  and version and the CPU, :func:`softctl._jit._salt`), the arguments other than the source and
  the object (the flags, in order) and the source's bytes. It is copied to ``OBJECT`` when it is
  there and matches the SHA-256 kept beside it (``<key>.o.sha256``); otherwise ``COMPILER ARG...``
  runs, and what it writes is kept (its checksum first, then the object, each under a temporary
  name, then renamed, so a process that reads it meets a whole file or none).
- Any other call (linking) runs ``COMPILER ARG...`` as it is.

The compiler's exit status is this script's; if the folder cannot be written, the object is
still compiled, only not kept.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import sys


def key(salt: str, args: list[str], source: str) -> str | None:
    """The hex key of compiling ``source`` with ``args`` (without the source and the object), or
    None when the source cannot be read."""
    try:
        with open(source, "rb") as f:
            text = f.read()
    except OSError:
        return None
    digest = hashlib.sha256(salt.encode())
    for arg in args:
        digest.update(b"\0" + arg.encode())
    digest.update(b"\0\0" + text)
    return digest.hexdigest()


def split(args: list[str]) -> tuple[str, str, list[str]] | None:
    """``(source, object, the other args)`` of a compile-only call, else None."""
    if "-c" not in args or args.count("-o") != 1:
        return None
    out = args.index("-o")
    if out + 1 >= len(args):
        return None
    rest = args[:out] + args[out + 2:]
    sources = [a for a in rest if a.endswith(".c")]
    if len(sources) != 1:
        return None
    return sources[0], args[out + 1], [a for a in rest if a != sources[0]]


def main(argv: list[str]) -> int:
    if len(argv) < 3:
        print("usage: _object_cache.py FOLDER SALT COMPILER ARG...", file=sys.stderr)
        return 2
    folder, salt, compiler, args = argv[0], argv[1], argv[2], argv[3:]
    call = split(args)
    name = None if call is None else key(salt, call[2], call[0])
    if call is None or name is None:
        return subprocess.run([compiler, *args]).returncode
    kept = os.path.join(folder, name + ".o")
    if intact(kept):
        try:
            shutil.copyfile(kept, call[1])
            return 0
        except OSError:
            pass
    status = subprocess.run([compiler, *args]).returncode
    if status == 0:        # kept, or a damaged one replaced: its checksum first, then the object
        try:
            os.makedirs(folder, exist_ok=True)
            with open(call[1], "rb") as f:
                digest = hashlib.sha256(f.read()).hexdigest()
            replace(kept + ".sha256", digest.encode())
            partial = f"{kept}.{os.getpid()}"
            shutil.copyfile(call[1], partial)
            clear_way(kept)
            os.replace(partial, kept)
        except OSError:
            pass
    return status


def intact(kept: str) -> bool:
    """``kept`` is there and matches the SHA-256 kept beside it: an object cut short, garbage, or
    without its checksum is compiled again and replaced (issue 35: a corrupt one was copied back
    on every run, and the plant ran interpreted)."""
    try:
        with open(kept, "rb") as f:
            data = f.read()
        with open(kept + ".sha256", encoding="ascii") as f:
            return f.read().strip() == hashlib.sha256(data).hexdigest()
    except (OSError, UnicodeDecodeError):
        return False


def replace(path: str, data: bytes) -> None:
    partial = f"{path}.{os.getpid()}"
    with open(partial, "wb") as f:
        f.write(data)
    clear_way(path)
    os.replace(partial, path)


def clear_way(path: str) -> None:
    """A folder where the entry goes (a damaged cache) would stop the rename: removed, as
    softctl.cache.clear_way does for the rest (this script imports nothing of softctl's)."""
    if os.path.isdir(path) and not os.path.islink(path):
        shutil.rmtree(path)


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
