#!/usr/bin/env python3
"""Adds damaged variants of the valid seeds in a corpus directory (see README.md; models are
first slimmed to an empty meta JSON):
truncations, bit flips, a wrong version and (for models) an oversized header whose
checksums are recomputed so that the reader gets past them. Usage: make_variants.py DIR KIND
with KIND one of model, hdr, exr."""
import struct
import sys
import zlib
from pathlib import Path


def fix_model_crcs(b: bytearray) -> None:
    count = struct.unpack_from("<I", b, 72)[0]
    header = 80 + 32 * count
    for k in range(count):
        o = 80 + 32 * k
        off, size = struct.unpack_from("<QQ", b, o + 8)
        if off + size <= len(b):
            struct.pack_into("<I", b, o + 24, zlib.crc32(b[off:off + size]))
    b[76:80] = b"\0\0\0\0"
    struct.pack_into("<I", b, 76, zlib.crc32(b[:header]))


def slim_model(data: bytes) -> bytes:
    """The same model with its meta JSON replaced by `{}`, laid out as `Model::to_bytes` does
    (sections at 64-byte aligned offsets after the header), so that seeds stay small."""
    count = struct.unpack_from("<I", data, 72)[0]
    header = 80 + 32 * count
    entries = [struct.unpack_from("<IIQQ", data, 80 + 32 * k) for k in range(count)]
    payloads = [b"{}" if sid == 2 else data[off:off + size] for sid, _, off, size in entries]
    out = bytearray(data[:header])
    at = -(-header // 64) * 64
    for k, ((sid, elem, _, _), p) in enumerate(zip(entries, payloads)):
        struct.pack_into("<IIQQI", out, 80 + 32 * k, sid, elem, at, len(p), zlib.crc32(p))
        out += b"\0" * (at - len(out)) + p
        at = -(-len(out) // 64) * 64
    out += b"\0" * (at - len(out))
    fix_model_crcs(out)
    return bytes(out)


def variants(data: bytes, kind: str):
    n = len(data)
    for cut in sorted({7, 40, 79, n // 3, n // 2, n - 1}):
        if 0 < cut < n:
            yield f"trunc{cut}", data[:cut]
    for pos in sorted({9, 30, 77, n // 2, n - 5}):
        if pos < n:
            b = bytearray(data)
            b[pos] ^= 0x10
            yield f"flip{pos}", bytes(b)
    if kind == "model":
        for name, off, val in [
            ("version2", 8, 2),
            ("cube65536", 24, 65536),
            ("width4e9", 16, 0xFFFF_FFFF),
            ("nglobal0", 28, 0),
            ("count12", 72, 12),
        ]:
            b = bytearray(data)
            struct.pack_into("<I", b, off, val)
            fix_model_crcs(b)
            yield name, bytes(b)
    elif kind == "hdr":
        head, _, body = data.partition(b"\n\n")
        lines = body.split(b"\n", 1)
        rest = lines[1] if len(lines) > 1 else b""
        for name, dims in [
            ("huge", b"-Y 1000000 +X 2000000"),
            ("zero", b"-Y 0 +X 0"),
            ("flipped", b"+Y 2 +X 4"),
        ]:
            yield name, head + b"\n\n" + dims + b"\n" + rest
        # Header lines seen in the real maps of assets/envmaps (see assets/LICENSES.md).
        quirks = b"\nGAMMA=1\nPRIMARIES=0 0 0 0 0 0 0 0\nEXPOSURE=1.0\n# a comment"
        yield "quirks", head + quirks + b"\n\n" + body
    elif kind == "exr":
        b = bytearray(data)
        b[4] = 3  # version field
        yield "version3", bytes(b)
        i = data.find(b"dataWindow")
        if i >= 0:
            # box2i after the name, type name and size: xMin yMin xMax yMax.
            j = data.find(b"box2i\0", i) + 6 + 4
            for name, (xmax, ymax) in [
                ("huge_window", (0x3FFF_FFF0, 0x1FFF_FFF0)),
                ("big_window", (65535, 32767)),
                ("bad_window", (-5, 3)),
                ("wide_window", (0x3FFF_FFF0, 7)),
            ]:
                b = bytearray(data)
                struct.pack_into("<iiii", b, j, 0, 0, xmax, ymax)
                yield name, bytes(b)


def main() -> None:
    d, kind = Path(sys.argv[1]), sys.argv[2]
    for p in sorted(d.iterdir()):
        if "." not in p.name:
            continue
        data = p.read_bytes()
        if kind == "model":
            data = slim_model(data)
            p.write_bytes(data)
        for tag, v in variants(data, kind):
            (d / f"{p.stem}_{tag}{p.suffix}").write_bytes(v)


if __name__ == "__main__":
    main()
