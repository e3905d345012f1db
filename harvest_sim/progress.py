"""Progress of one episode on stderr (a tqdm bar over the candidates)."""

from __future__ import annotations

import sys
from collections.abc import Callable


class EpisodeProgress:
    """``progress(event, info)`` from the policy: a bar over the candidates with the current one;
    ``forward`` also gets every event (a caller's own hook)."""

    def __init__(self, enabled: bool, forward: Callable[[str, dict], None] | None = None) -> None:
        self.bar = None
        self.enabled = enabled and sys.stderr is not None
        self.forward = forward

    def __call__(self, event: str, info: dict) -> None:
        if self.forward is not None:
            self.forward(event, info)
        if not self.enabled:
            return
        from tqdm import tqdm

        if event == "station":  # a whole row: one bar over the candidates of every station
            if self.bar is None:
                self.bar = tqdm(total=0, desc="row", unit="candidate", file=sys.stderr,
                                leave=True, dynamic_ncols=True)
            self.bar.set_description(f"row: station {info['index']} at x = {info['x']:.2f} m")
        elif event == "scanned" and "station" in info and self.bar is not None:
            self.bar.total += info["detections"]
            self.bar.refresh()
        elif event == "scanned":
            self.bar = tqdm(total=info["detections"], desc="harvest", unit="candidate",
                            file=sys.stderr, leave=True, dynamic_ncols=True)
        elif self.bar is not None and event == "candidate":
            self.bar.set_postfix_str(f"candidate {info['index']}")
        elif self.bar is not None and event == "candidate_done":
            self.bar.set_postfix_str(f"candidate {info['index']}: {info['outcome']}")
            self.bar.update(1)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()
