"""python3 -m toonsynth.demo OUT_DIR [--size 512] [--seed 0] [--frames 24] [--on-twos | --every K]"""
import argparse
import sys
import time

from .generate import write_demo


def main(argv=None):
    ap = argparse.ArgumentParser(prog="python3 -m toonsynth.demo",
                                 description="Generate the ToonSynth demo data set (docs/demo.md).")
    ap.add_argument("out_dir", help="output folder (created; existing demo files are overwritten)")
    ap.add_argument("--size", type=int, default=512, help="square resolution in pixels (default 512)")
    ap.add_argument("--seed", type=int, default=0, help="random seed of every paint stroke (default 0)")
    ap.add_argument("--frames", type=int, default=24, help="frames in the source walk cycle (default 24)")
    group = ap.add_mutually_exclusive_group()
    group.add_argument("--on-twos", action="store_const", const=2, dest="every",
                       help="paint only every second source frame, as animators do")
    group.add_argument("--every", type=int, help="paint only every K-th source frame")
    ap.add_argument("--workers", type=int, default=2, help="processes painting frames (default 2)")
    ap.set_defaults(every=1)
    args = ap.parse_args(argv)
    start = time.perf_counter()
    try:
        manifest = write_demo(args.out_dir, args.size, args.seed, args.frames, args.every, args.workers)
    except (ValueError, OSError) as exc:
        print("toonsynth.demo: error: %s" % exc, file=sys.stderr)
        return 2
    print("Saved: '%s/manifest.json' (%d exemplar frames, %d layers, %.1f s)"
          % (args.out_dir, len(manifest["exemplar"]["frames"]), len(manifest["template"]["layers"]),
             time.perf_counter() - start))
    return 0


if __name__ == "__main__":
    sys.exit(main())
