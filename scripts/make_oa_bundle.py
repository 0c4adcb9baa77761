"""Build the shipped ``oa`` bundle: the confined-space actor and the stage-4 actor in one file,
each with its safety layer pinned (every setting of the filter and the detour stored).

    python scripts/make_oa_bundle.py CONFINED.pt STAGE4.pt -o rmfcli/policies/oa.pt

The stage-4 actor flies sensors whose vertical field ends below ``--narrow-below`` degrees (a
VLP-16's +15°): the confined actor learned to read roofs and floors in the outer stacks that
such a sensor fills only in part (docs/results.md, "One pilot").
"""

from __future__ import annotations

import argparse
import json
import tempfile
from pathlib import Path

from rmfcli.layer.settings import LayerSettings
from rmfcli.rl.policy_file import METADATA_FILE, load_policy, save_bundle, save_policy


def pinned(source: Path, out: Path, layer: LayerSettings) -> Path:
    """``source`` re-saved with ``layer`` pinned in its metadata (its weights unchanged)."""
    policy = load_policy(source)
    meta = {k: v for k, v in policy.metadata.items() if k not in ("safety_filter",)}
    meta["safety_layer"] = layer.to_dict()
    return save_policy(policy.module, meta, out)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("confined", type=Path)
    parser.add_argument("stage4", type=Path)
    parser.add_argument("-o", "--out", type=Path, required=True)
    parser.add_argument("--narrow-below", type=float, default=20.0)
    args = parser.parse_args()
    layer = LayerSettings()
    with tempfile.TemporaryDirectory() as folder:
        wide = pinned(args.confined, Path(folder) / "confined.pt", layer)
        narrow = pinned(args.stage4, Path(folder) / "stage4.pt", layer)
        save_bundle(
            wide,
            "confined",
            [("stage4", narrow, args.narrow_below)],
            args.out,
            note="one policy for every place: the confined actor, and the stage-4 actor for a "
            f"sensor whose field ends below {args.narrow_below:g} degrees",
        )
    meta = load_policy(args.out).metadata
    print(json.dumps({k: meta[k] for k in ("variant", "variants")}, indent=2))
    print(f"wrote {args.out} ({METADATA_FILE}: safety_layer pinned in both variants)")


if __name__ == "__main__":
    main()
