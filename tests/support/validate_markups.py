"""Validates a markups file against 3D Slicer's published markups schema (1.0.3, in
tests/support/slicer) with the independent `jsonschema` package, and prints what it found
as one JSON line: the markup types, control points and measured lengths.

Usage: validate_markups.py FILE.mrk.json
"""
import json
import pathlib
import sys

import jsonschema

schema_path = pathlib.Path(__file__).parent / "slicer" / "markups-schema-v1.0.3.json"
schema = json.loads(schema_path.read_text())
doc = json.loads(pathlib.Path(sys.argv[1]).read_text())
jsonschema.validate(instance=doc, schema=schema, cls=jsonschema.Draft7Validator)
out = [
    {
        "type": m["type"],
        "coordinateSystem": m.get("coordinateSystem"),
        "points": [p["position"] for p in m.get("controlPoints", [])],
        "length": next((x["value"] for x in m.get("measurements", []) if x.get("name") == "length"), None),
    }
    for m in doc["markups"]
]
print(json.dumps({"valid": True, "markups": out}))
