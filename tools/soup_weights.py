"""Average LTNet weights files fine-tuned from one start into one (a uniform "model soup").

    python tools/soup_weights.py runs/soup.pt runs/ft_a/final.pt runs/ft_b/final.pt ...

Each input is a file ``model.save`` wrote (EMA snapshots ema_step_<N>.pt, final.pt); the output
is one as well, with the first input's max_disp and warp rounding. Score it with
``python -m bench.checkpoints`` like any snapshot (docs/default_weights.md, "Soups").
"""

from __future__ import annotations

import argparse

from ltnet.model.loading import load_saved
from ltnet.train.averaging import average_weights


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("out", help="the averaged weights file to write")
    parser.add_argument("inputs", nargs="+", help="two or more LTNet weights files")
    args = parser.parse_args()
    models = [load_saved(path) for path in args.inputs]
    if len({(m.max_disp, m.warp_rounding) for m in models}) > 1:
        parser.error("the inputs differ in max_disp or warp rounding")
    average_weights(models).save(args.out)
    print(f"averaged {len(models)} weights files into {args.out}")


if __name__ == "__main__":
    main()
