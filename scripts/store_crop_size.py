"""Store the mined crop size inside model files written before `nerfels train` did
(issue 24: a model carries what it needs, never a path to a side file).

    python scripts/store_crop_size.py MODEL.pt [MODEL.pt ...] --crop-size 32

Everything else in each file is kept as it is (weights, codes, optimiser state,
history); the file is replaced atomically.  The shipped models were mined with 32 px
crops (scripts/make_textured_models.sh, assets/README.md).
"""

from __future__ import annotations

import argparse

from nerfels.train.checkpoint import FORMAT, VERSION, read_checkpoint_file, write_checkpoint_file


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("models", nargs="+")
    parser.add_argument("--crop-size", type=int, required=True)
    args = parser.parse_args()
    for path in args.models:
        blob = read_checkpoint_file(path, FORMAT, VERSION, "nerfels model", "")
        blob["meta"] = {**blob.get("meta", {}), "crop_size": int(args.crop_size)}
        write_checkpoint_file(path, blob)
        print(f"{path}: crop_size {args.crop_size} stored")


if __name__ == "__main__":
    main()
