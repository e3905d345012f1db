"""Cut the README's picture and short clip out of a run's video (developer tool).

Usage (from the repository root, after ``harvest-sim run --video --out runs/readme``)::

    PYTHONPATH=. python tools/make_readme_media.py runs/readme/video.mp4 --start 18 --seconds 9

Writes ``docs/media/harvest.gif`` (the clip: every k-th frame of the chosen window, scaled down)
and ``docs/media/harvest.png`` (the window's middle frame at full size).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import imageio.v2 as imageio
import numpy as np
from PIL import Image


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("video", type=Path, help="a run's video.mp4")
    ap.add_argument("--start", type=float, default=0.0, help="window start [s of video]")
    ap.add_argument("--seconds", type=float, default=9.0, help="window length [s of video]")
    ap.add_argument("--fps", type=float, default=10.0, help="clip frame rate [1/s]")
    ap.add_argument("--width", type=int, default=480, help="clip width [px]")
    ap.add_argument("--out", type=Path, default=Path("docs/media"), help="output folder")
    args = ap.parse_args()

    reader = imageio.get_reader(str(args.video))
    fps = float(reader.get_meta_data().get("fps", 30.0))
    first = int(round(args.start * fps))
    last = first + int(round(args.seconds * fps))
    step = max(1, int(round(fps / args.fps)))
    frames, middle = [], None
    for k, frame in enumerate(reader):
        if k < first:
            continue
        if k >= last:
            break
        if k == (first + last) // 2:
            middle = frame
        if (k - first) % step == 0:
            img = Image.fromarray(np.asarray(frame))
            height = int(round(img.height * args.width / img.width))
            frames.append(img.resize((args.width, height), Image.LANCZOS))
    reader.close()
    if not frames:
        raise SystemExit(f"{args.video}: no frames in [{args.start}, {args.start + args.seconds}] s")
    args.out.mkdir(parents=True, exist_ok=True)
    gif = args.out / "harvest.gif"
    frames[0].save(gif, save_all=True, append_images=frames[1:], duration=int(1000 / args.fps),
                   loop=0, optimize=True)
    still = args.out / "harvest.png"
    Image.fromarray(np.asarray(middle if middle is not None else frames[-1])).save(still)
    print(f"wrote {gif} ({len(frames)} frames, {gif.stat().st_size / 1e6:.1f} MB) and {still}")


if __name__ == "__main__":
    main()
