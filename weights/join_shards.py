#!/usr/bin/python3
"""Join a checkpoint shipped as shards (`split` pieces) back into one file.

  join_shards.py DIR OUT.pth      joins DIR/part_* in order into OUT.pth

The official NeMO repository ships its checkpoint as `checkpoints/part_*`, to be
concatenated into `checkpoint.pth`. The shard names must form one unbroken `split` sequence
(part_aa, part_ab, ... or part_00, part_01, ...), every shard but the last must have the
same size and the last no more, and the result must be a complete zip archive (what
torch.save writes) whose records all pass their CRC. Anything else is one line on stderr
and exit status 1; OUT is written to a temporary name next to it and renamed into place.
"""
import os
import string
import sys
import zipfile


class ShardError(Exception):
    pass


def suffix_index(suffix):
    """Position of a `split` suffix in its sequence (aa=0, ab=1, ...; 00=0, 01=1, ...)."""
    if suffix.isdigit():
        return int(suffix)
    if suffix and all(c in string.ascii_lowercase for c in suffix):
        n = 0
        for c in suffix:
            n = n * 26 + ord(c) - ord("a")
        return n
    raise ShardError(f"shard part_{suffix} is not named like split's pieces (part_aa, part_ab, ... or part_00, ...)")


def shard_paths(directory):
    try:
        names = sorted(n for n in os.listdir(directory) if n.startswith("part_"))
    except OSError as e:
        raise ShardError(f"cannot list {directory}: {e.strerror}")
    if not names:
        raise ShardError(f"{directory} holds no shards part_*")
    suffixes = [n[len("part_"):] for n in names]
    if len({len(s) for s in suffixes}) != 1:
        raise ShardError(f"shard names in {directory} have suffixes of different lengths: {', '.join(names)}")
    for want, (name, suffix) in enumerate(zip(names, suffixes)):
        if suffix_index(suffix) != want:
            before = f"after {names[want - 1]}" if want else "first"
            raise ShardError(f"a shard is missing in {directory}: {name} comes {before}")
    return [os.path.join(directory, n) for n in names]


def check_sizes(paths):
    sizes = [os.path.getsize(p) for p in paths]
    for p, s in zip(paths[:-1], sizes[:-1]):
        if s != sizes[0]:
            raise ShardError(f"shard {p} is truncated: {s} bytes, the shards before the last have {sizes[0]}")
    if sizes[-1] == 0 or sizes[-1] > sizes[0]:
        raise ShardError(f"last shard {paths[-1]} has {sizes[-1]} bytes, expected 1 to {sizes[0]}")


def check_archive(path, last_shard):
    try:
        with zipfile.ZipFile(path) as z:
            bad = z.testzip()
    except (zipfile.BadZipFile, OSError, EOFError) as e:
        raise ShardError(f"the joined shards are not a complete checkpoint ({e}); "
                         f"is the last shard {last_shard} truncated?")
    if bad is not None:
        raise ShardError(f"the joined shards are corrupt: record {bad} fails its CRC check")


def join(directory, out):
    paths = shard_paths(directory)
    if len(paths) > 1:
        check_sizes(paths)
    tmp = f"{out}.tmp{os.getpid()}"
    try:
        with open(tmp, "wb") as f:
            for p in paths:
                with open(p, "rb") as shard:
                    while True:
                        block = shard.read(1 << 24)
                        if not block:
                            break
                        f.write(block)
            f.flush()
            os.fsync(f.fileno())
        check_archive(tmp, paths[-1])
        os.replace(tmp, out)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    return len(paths)


def main(argv=None):
    argv = sys.argv[1:] if argv is None else argv
    if argv in (["-h"], ["--help"]):
        print(__doc__.strip())
        return 0
    if len(argv) != 2:
        print("usage: join_shards.py DIR OUT.pth (see --help)", file=sys.stderr)
        return 2
    try:
        n = join(argv[0], argv[1])
    except (ShardError, OSError) as e:
        print(f"join_shards: {e}", file=sys.stderr)
        return 1
    print(f"joined {n} shards into {argv[1]}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
