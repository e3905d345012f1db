"""Which detector an episode runs, loaded once and guarded on every frame.

:func:`build_detector` is the one entry point an episode calls. The scenario field
``perception.detector`` (or ``--detector``) names the detector (docs/CONTRACTS.md §4a):

- ``builtin``: :class:`perception.GrapeDetector` with the scenario's perception settings;
- ``oracle``: :class:`harvest_sim.oracle.OracleDetector`, the only detector that gets the world
  (truth); every report of a run with it says ``"oracle": true``;
- ``"package.module:factory"`` or ``"path/to/file.py:factory"``: a user's factory, called as
  ``factory(perception_config, **perception.detector_options)``; it must return an object with
  ``detect(frame: perception.RgbdFrame) -> list[BunchDetection | CutPointDetection]``. A relative
  file path is looked up beside the scenario file, then in the current directory.

Loading problems (no such module or file, no such factory, the factory raises, the object has no
``detect``) are bad input: a :class:`DetectorLoadError` (exit 2) naming the field. Problems while
running are not: :class:`GuardedDetector` catches a ``detect`` that raises or returns something
that is not a list (that view gives no detections) and drops single bad detections (NaN or
infinite values, outside the camera's range or view, wrong types; :mod:`perception.guard`), logs
and counts each, and :meth:`GuardedDetector.stats` reports them for report.json. A user's
``detect`` runs in a daemon thread bounded by ``perception.detector_timeout_s``: one that does
not return in time gives no detections for that view, and while it still hangs later views are
skipped without calling it again (a hung thread cannot be killed; being a daemon, it does not
keep the process alive at exit).
"""

from __future__ import annotations

import hashlib
import importlib
import importlib.util
import logging
import sys
import threading
import time
from collections import Counter
from collections.abc import Callable
from pathlib import Path
from typing import Any

from harvest_sim.config.perception import detector_kind
from harvest_sim.exceptions import ScenarioError
from perception.guard import DetectorOutputError, check_detections
from perception.types import BunchDetection, RgbdFrame

log = logging.getLogger(__name__)

#: Frame errors and rejections logged at WARNING before the rest go to DEBUG (project's choice:
#: a detector that fails on every frame should not flood the log; all are counted).
LOGGED_PER_KIND = 3
#: Rejection messages kept verbatim in stats() (project's choice).
KEPT_MESSAGES = 5

ViewObserver = Callable[[RgbdFrame, list[BunchDetection]], None]


class DetectorLoadError(ScenarioError):
    """The scenario's detector cannot be loaded or built (bad input, exit status 2)."""


class DetectorTimeout(Exception):
    """A user's ``detect`` did not return within the timeout (or an earlier call still hangs)."""


class _BoundedCall:
    """``fn(arg)`` in a daemon thread; :meth:`result` waits up to a timeout."""

    def __init__(self, fn: Callable, arg: Any) -> None:
        self.done = threading.Event()
        self.value: Any = None
        self.error: BaseException | None = None
        threading.Thread(target=self._run, args=(fn, arg), daemon=True,
                         name="harvest-sim-detect").start()

    def _run(self, fn: Callable, arg: Any) -> None:
        try:
            self.value = fn(arg)
        except BaseException as exc:  # handed to the caller's thread
            self.error = exc
        finally:
            self.done.set()

    def result(self, timeout_s: float) -> Any:
        if not self.done.wait(timeout_s):
            raise DetectorTimeout(f"detect() did not return within {timeout_s:g} s "
                                  "(perception.detector_timeout_s); abandoned")
        if self.error is not None:
            raise self.error
        return self.value


class GuardedDetector:
    """A detector whose ``detect`` never raises, with counts of what went wrong.

    Args:
        inner: any object with ``detect(frame)``.
        kind: ``builtin``, ``oracle``, ``module`` or ``file``.
        source: the ``perception.detector`` value it was built from.
        min_range_m, max_range_m: the camera's depth range [m]; a cut point outside is refused.
        timeout_s: bound of one ``detect`` call [s] (it then runs in a daemon thread); None runs
            it inline, unbounded (the builtin and oracle detectors).
    """

    def __init__(self, inner: Any, kind: str, source: str, min_range_m: float,
                 max_range_m: float, timeout_s: float | None = None) -> None:
        self.inner = inner
        self.timeout_s = None if timeout_s is None else float(timeout_s)
        self._hung: _BoundedCall | None = None
        self.frames_timed_out = 0
        self.frames_skipped_hung = 0
        self.kind = kind
        self.source = source
        self.min_range_m, self.max_range_m = float(min_range_m), float(max_range_m)
        self.observers: list[ViewObserver] = []
        self.frames = 0
        self.frame_errors = 0
        self.first_error: str | None = None
        self.accepted = 0
        self.rejections: Counter[str] = Counter()
        self.rejection_messages: list[str] = []
        self.detect_time_s = 0.0

    @property
    def oracle(self) -> bool:
        """True when detections come from the simulator's truth."""
        return self.kind == "oracle"

    def add_observer(self, observer: ViewObserver) -> None:
        """Call ``observer(frame, detections)`` after every view (recording, video)."""
        self.observers.append(observer)

    def _frame_error(self, frame: RgbdFrame, message: str) -> None:
        self.frame_errors += 1
        if self.first_error is None:
            self.first_error = message
        level = logging.WARNING if self.frame_errors <= LOGGED_PER_KIND else logging.DEBUG
        log.log(level, "detector %s, frame at t = %.2f s: %s; this view gives no detections",
                self.source, frame.stamp, message)

    def detect(self, frame: RgbdFrame) -> list[BunchDetection]:
        """The inner detector's valid detections of ``frame``; [] when it failed."""
        self.frames += 1
        t0 = time.perf_counter()
        try:
            raw = self._call(frame)
        except DetectorTimeout as exc:
            self.detect_time_s += time.perf_counter() - t0
            self._frame_error(frame, str(exc))
            return self._notify(frame, [])
        except Exception as exc:  # a user's detector may fail in any way; the run goes on
            self.detect_time_s += time.perf_counter() - t0
            self._frame_error(frame, f"detect() raised {type(exc).__name__}: {exc}")
            return self._notify(frame, [])
        self.detect_time_s += time.perf_counter() - t0
        try:
            accepted, rejected = check_detections(raw, frame, min_range_m=self.min_range_m,
                                                  max_range_m=self.max_range_m)
        except DetectorOutputError as exc:
            self._frame_error(frame, str(exc))
            return self._notify(frame, [])
        for r in rejected:
            self.rejections[r.reason] += 1
            if len(self.rejection_messages) < KEPT_MESSAGES:
                self.rejection_messages.append(r.message)
            total = sum(self.rejections.values())
            level = logging.WARNING if total <= LOGGED_PER_KIND else logging.DEBUG
            log.log(level, "detector %s, frame at t = %.2f s: dropped %s (%s)", self.source,
                    frame.stamp, r.message, r.reason)
        self.accepted += len(accepted)
        return self._notify(frame, accepted)

    def _call(self, frame: RgbdFrame) -> Any:
        """``inner.detect(frame)``, bounded by ``timeout_s`` when set."""
        if self.timeout_s is None:
            return self.inner.detect(frame)
        if self._hung is not None:
            if not self._hung.done.is_set():
                self.frames_skipped_hung += 1
                raise DetectorTimeout("skipped: an earlier detect() call still has not "
                                      "returned (abandoned after "
                                      f"{self.timeout_s:g} s)")
            self._hung = None  # it came back late; its result is discarded
        call = _BoundedCall(self.inner.detect, frame)
        try:
            return call.result(self.timeout_s)
        except DetectorTimeout:
            self.frames_timed_out += 1
            self._hung = call
            raise

    def _notify(self, frame: RgbdFrame, detections: list[BunchDetection]) -> list:
        for observer in self.observers:
            try:
                observer(frame, detections)
            except Exception as exc:  # an observer must not stop the harvest
                log.warning("view observer %r failed: %s", observer, exc)
        return detections

    def stats(self) -> dict[str, Any]:
        """JSON-ready counts for report.json (``detector`` key)."""
        rejected = sum(self.rejections.values())
        out: dict[str, Any] = {
            "kind": self.kind, "source": self.source, "oracle": self.oracle,
            "frames": self.frames, "frames_with_error": self.frame_errors,
            "first_error": self.first_error, "detections_accepted": self.accepted,
            "detections_rejected": rejected, "rejected_by_reason": dict(self.rejections),
            "rejection_examples": list(self.rejection_messages),
            "detect_time_s": self.detect_time_s,
            "timeout_s": self.timeout_s, "frames_timed_out": self.frames_timed_out,
            "frames_skipped_hung": self.frames_skipped_hung,
            "verdict": self.verdict(),
        }
        inner_stats = getattr(self.inner, "stats", None)
        if self.kind in ("builtin", "oracle") and callable(inner_stats):
            out["inner"] = inner_stats()
        return out

    def verdict(self) -> str:
        """One sentence: did the detector work, and if not, why nothing may have been picked."""
        if self.frames == 0:
            return "the detector saw no frame"
        if self.frame_errors == self.frames:
            return (f"the detector failed on every frame ({self.frames}); no detection reached "
                    f"the planner, so nothing could be picked. First error: {self.first_error}")
        note = "truth-derived detections (oracle)" if self.oracle else "ok"
        if self.frame_errors or self.rejections:
            note += (f"; {self.frame_errors} of {self.frames} frames failed, "
                     f"{sum(self.rejections.values())} detections dropped")
        return note


def _module_factory(module_name: str, name: str, field: str) -> Callable:
    try:
        module = importlib.import_module(module_name)
    except Exception as exc:
        raise DetectorLoadError(f"{field}: cannot import module {module_name!r} "
                                f"({type(exc).__name__}: {exc}); allowed: an importable "
                                "'package.module:factory'") from exc
    return _attribute(module, name, module_name, field)


def _file_factory(path_text: str, name: str, field: str, base_dir: Path | None) -> Callable:
    path = Path(path_text).expanduser()
    candidates = [path] if path.is_absolute() else \
        [d / path for d in (base_dir, Path.cwd()) if d is not None]
    found = next((c for c in candidates if c.is_file()), None)
    if found is None:
        tried = ", ".join(str(c) for c in candidates)
        raise DetectorLoadError(f"{field}: detector file {path_text!r} not found (tried {tried}); "
                                "allowed: an existing 'path/to/file.py:factory'")
    found = found.resolve()
    digest = hashlib.sha1(str(found).encode()).hexdigest()[:10]
    module_name = f"harvest_sim_user_detector_{found.stem}_{digest}"
    module = sys.modules.get(module_name)
    if module is None:
        spec = importlib.util.spec_from_file_location(module_name, found)
        if spec is None or spec.loader is None:
            raise DetectorLoadError(f"{field}: {found} is not a Python module")
        module = importlib.util.module_from_spec(spec)
        sys.modules[module_name] = module  # dataclasses and pickling look modules up here
        try:
            spec.loader.exec_module(module)
        except Exception as exc:
            sys.modules.pop(module_name, None)
            raise DetectorLoadError(f"{field}: importing {found} failed "
                                    f"({type(exc).__name__}: {exc})") from exc
    return _attribute(module, name, str(found), field)


def _attribute(module: Any, name: str, where: str, field: str) -> Callable:
    factory = getattr(module, name, None)
    if not callable(factory):
        public = sorted(n for n in dir(module) if not n.startswith("_")
                        and callable(getattr(module, n)))
        raise DetectorLoadError(f"{field}: {where} has no callable {name!r}; allowed: "
                                f"{', '.join(public) or 'none found'}")
    return factory


def load_factory(spec: str, base_dir: Path | None = None,
                 field: str = "perception.detector") -> Callable:
    """The factory a ``"module:factory"`` or ``"file.py:factory"`` value names."""
    source, _, name = spec.rpartition(":")
    if detector_kind(spec) == "file":
        return _file_factory(source, name, field, base_dir)
    return _module_factory(source, name, field)


def build_detector(scenario, world=None, seed: int = 0) -> GuardedDetector:
    """The guarded detector of ``scenario.perception.detector`` for one episode.

    Args:
        scenario: the validated :class:`~harvest_sim.scenario.Scenario`.
        world: the episode's world; only the oracle receives it (it needs truth).
        seed: the episode seed (the oracle's noise).

    Raises:
        DetectorLoadError: the detector cannot be loaded or built (bad input).
    """
    perception = scenario.perception
    spec = perception.detector
    kind = detector_kind(spec)
    where = f"{scenario.source_path}: " if scenario.source_path is not None else ""
    field = f"{where}perception.detector"
    if kind == "builtin":
        from perception.detector import GrapeDetector

        inner: Any = GrapeDetector(perception.to_detector_config())
    elif kind == "oracle":
        if world is None:
            raise DetectorLoadError(f"{field}: the oracle needs the world; allowed: builtin or a "
                                    "user's factory when no world is built")
        from harvest_sim.oracle import OracleDetector

        inner = OracleDetector(world, perception.oracle, seed,
                               tuple(scenario.world.bunches.varieties))
    else:
        base = scenario.source_path.parent if scenario.source_path is not None else None
        factory = load_factory(spec, base, field)
        try:
            inner = factory(perception, **perception.detector_options)
        except Exception as exc:
            raise DetectorLoadError(f"{field}: {spec} raised {type(exc).__name__}: {exc} "
                                    f"(options {perception.detector_options})") from exc
        if not callable(getattr(inner, "detect", None)):
            raise DetectorLoadError(f"{field}: {spec} returned a {type(inner).__name__} without "
                                    "a detect(frame) method; allowed: an object with "
                                    "detect(frame) -> list[BunchDetection]")
    cam = scenario.camera
    timeout = None if kind in ("builtin", "oracle") else perception.detector_timeout_s
    guarded = GuardedDetector(inner, kind, spec, cam.near_m, cam.far_m, timeout)
    log.info("detector: %s (%s)%s", spec, kind, " — truth-derived" if guarded.oracle else "")
    return guarded


def guard_detector(inner: Any, scenario) -> GuardedDetector:
    """An object with ``detect(frame)`` given in code (``harvest_sim.run_episode(detector=…)``),
    guarded like a loaded one."""
    if not callable(getattr(inner, "detect", None)):
        raise DetectorLoadError(f"detector: a {type(inner).__name__} without a detect(frame) "
                                "method; allowed: an object with detect(frame) -> "
                                "list[BunchDetection]")
    cam = scenario.camera
    return GuardedDetector(inner, "object", type(inner).__name__, cam.near_m, cam.far_m,
                           scenario.perception.detector_timeout_s)


def with_detector(scenario, spec: str | None):
    """``scenario`` with ``perception.detector`` replaced by ``spec`` (None: unchanged).

    A relative file path in ``spec`` is made absolute against the current directory (a CLI
    option is relative to where the command runs; sweep workers may run elsewhere).
    """
    if spec is None:
        return scenario
    from pydantic import ValidationError

    from harvest_sim.config.perception import PerceptionConfig, check_detector_spec

    try:
        check_detector_spec(spec)
    except ValueError as exc:
        raise DetectorLoadError(f"--detector: {exc}") from exc
    if detector_kind(spec) == "file":
        source, _, name = spec.rpartition(":")
        path = Path(source).expanduser()
        if not path.is_absolute():
            path = (Path.cwd() / path).resolve()
        spec = f"{path}:{name}"
    data = {**scenario.perception.model_dump(), "detector": spec}
    try:
        perception = PerceptionConfig.model_validate(data)
    except ValidationError as exc:
        raise DetectorLoadError(f"--detector: {exc.errors()[0]['msg']}") from exc
    return scenario.model_copy(update={"perception": perception})
