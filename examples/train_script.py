"""A user's own training script as a flywheel stage (see examples/user_script.yaml).

flywheel passes paths and parameters through placeholders on the command line; the script
only has to write its outputs where it is told.
"""
import argparse
import json
import os

parser = argparse.ArgumentParser()
parser.add_argument("--data", required=True)
parser.add_argument("--out", required=True)
parser.add_argument("--lr", type=float, required=True)
args = parser.parse_args()

with open(args.data) as f:
    lines = f.read().splitlines()
# Anything resumable would keep its state in os.environ["FLYWHEEL_CHECKPOINT_DIR"].
with open(args.out, "w") as f:
    json.dump({"lines": len(lines), "lr": args.lr, "seed": int(os.environ["FLYWHEEL_SEED"])}, f)
