"""Validates pipeline files against schemas/pipeline.schema.json with an independent JSON
Schema validator (python-jsonschema, draft 2020-12), as an editor's yaml-language-server would.
Usage: check_schema.py SCHEMA good|bad FILE...: `good` files must validate, `bad` ones must not.
Prints each file's verdict and first error."""
import json
import sys

import jsonschema
import yaml

schema_path, expect, files = sys.argv[1], sys.argv[2], sys.argv[3:]
validator = jsonschema.Draft202012Validator(json.load(open(schema_path)))
wrong = []
for path in files:
    errors = sorted(validator.iter_errors(yaml.safe_load(open(path))), key=lambda e: e.path)
    first = f"{list(errors[0].absolute_path)}: {errors[0].message[:200]}" if errors else "valid"
    print(f"{path}: {first}")
    if bool(errors) != (expect == "bad"):
        wrong.append(path)
if wrong:
    sys.exit(f"expected {expect}: {wrong}")
