#!/usr/bin/env python3
"""Writes small glTF seeds for the gltf_scene target (see README.md): one triangle with
normals, indices, a material and a camera, as .gltf JSON (base64 data URI) and as .glb, and a
triangle strip without normals or indices. Usage: make_gltf_seeds.py DIR"""
import base64
import json
import struct
import sys
from pathlib import Path


def scene(buffer_uri, positions, normals, indices, mode):
    blob = b"".join(struct.pack("<3f", *p) for p in positions)
    views = [{"buffer": 0, "byteOffset": 0, "byteLength": len(blob)}]
    accessors = [{
        "bufferView": 0, "componentType": 5126, "count": len(positions), "type": "VEC3",
        "min": [min(p[i] for p in positions) for i in range(3)],
        "max": [max(p[i] for p in positions) for i in range(3)],
    }]
    attributes = {"POSITION": 0}
    if normals:
        off = len(blob)
        blob += b"".join(struct.pack("<3f", *n) for n in normals)
        views.append({"buffer": 0, "byteOffset": off, "byteLength": len(blob) - off})
        accessors.append({"bufferView": 1, "componentType": 5126, "count": len(normals),
                          "type": "VEC3"})
        attributes["NORMAL"] = 1
    prim = {"attributes": attributes, "mode": mode, "material": 0}
    if indices:
        off = len(blob)
        blob += b"".join(struct.pack("<H", i) for i in indices)
        blob += b"\0" * (-len(blob) % 4)
        views.append({"buffer": 0, "byteOffset": off, "byteLength": 2 * len(indices)})
        accessors.append({"bufferView": len(views) - 1, "componentType": 5123,
                          "count": len(indices), "type": "SCALAR"})
        prim["indices"] = len(accessors) - 1
    buf = {"byteLength": len(blob)}
    if buffer_uri:
        buf["uri"] = "data:application/octet-stream;base64," + base64.b64encode(blob).decode()
    doc = {
        "asset": {"version": "2.0"},
        "scene": 0,
        "scenes": [{"nodes": [0, 1]}],
        "nodes": [
            {"mesh": 0, "translation": [0, 0, -1], "scale": [2, 2, 2]},
            {"camera": 0, "translation": [0, 0, 3]},
        ],
        "cameras": [{"type": "perspective",
                     "perspective": {"yfov": 0.8, "znear": 0.01, "aspectRatio": 1.0}}],
        "meshes": [{"primitives": [prim]}],
        "materials": [{"pbrMetallicRoughness": {"baseColorFactor": [0.8, 0.5, 0.2, 1],
                                                "metallicFactor": 0.1,
                                                "roughnessFactor": 0.6}}],
        "buffers": [buf],
        "bufferViews": views,
        "accessors": accessors,
    }
    return doc, blob


def glb(doc, blob):
    js = json.dumps(doc, separators=(",", ":")).encode()
    js += b" " * (-len(js) % 4)
    blob += b"\0" * (-len(blob) % 4)
    body = struct.pack("<I4s", len(js), b"JSON") + js + struct.pack("<I4s", len(blob), b"BIN\0") + blob
    return struct.pack("<4sII", b"glTF", 2, 12 + len(body)) + body


def main():
    d = Path(sys.argv[1])
    tri = [(0, 0, 0), (1, 0, 0), (0, 1, 0)]
    n = [(0, 0, 1)] * 3
    doc, _ = scene(True, tri, n, [0, 1, 2], 4)
    (d / "triangle.gltf").write_text(json.dumps(doc))
    doc, blob = scene(False, tri, n, [0, 1, 2], 4)
    (d / "triangle.glb").write_bytes(glb(doc, blob))
    strip = [(0, 0, 0), (1, 0, 0), (0, 1, 0), (1, 1, 0)]
    doc, blob = scene(False, strip, None, None, 5)
    (d / "strip_no_normals.glb").write_bytes(glb(doc, blob))


if __name__ == "__main__":
    main()
