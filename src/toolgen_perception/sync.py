"""Approximate-time synchronisation of the cameras' cloud streams (ROS-free; the node feeds it).

Each camera keeps its last `buffer_depth` clouds. A set is built around a reference cloud: for every
live camera (one that delivered within `camera_timeout_s`), the buffered cloud whose header stamp is
nearest to the reference's, if within `sync_window_s`. `take` returns the newest complete set whose
reference is newer than the last one taken (complete: every camera of the rig; a silent camera's
cloud may only be late, as at start-up). When no set is complete, it returns the set with the most
cameras (the newest of those) among sets whose reference arrived at least `max_wait_s` ago (late clouds
had their time), naming the cameras it lacks, unless a newer set with more cameras is still gathering
(its late clouds may yet come). Times:
header stamps and receive times in seconds, on clocks of the caller's choice (stamps compare with
stamps, receive times with `now`).
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field

from toolgen_perception.config import StreamConfig


@dataclass(frozen=True)
class Frame:
    camera: str
    stamp_s: float  # header stamp
    received_s: float
    payload: object  # the message, converted only when fused


@dataclass
class SyncedSet:
    reference_stamp_s: float
    frames: dict[str, Frame]  # camera -> its cloud of the set
    missing: dict[str, str] = field(default_factory=dict)  # camera -> why it has none


class CloudSynchroniser:
    def __init__(self, cameras: list[str], config: StreamConfig | None = None):
        self.config = config or StreamConfig()
        self.cameras = list(cameras)
        self._buffers = {name: deque(maxlen=self.config.buffer_depth) for name in self.cameras}
        self._last_reference: float | None = None

    def add(self, camera: str, stamp_s: float, received_s: float, payload: object) -> None:
        if camera not in self._buffers:
            raise KeyError(f"unknown camera {camera!r}; the rig has {self.cameras}")
        self._buffers[camera].append(Frame(camera, stamp_s, received_s, payload))

    def live(self, now_s: float) -> list[str]:
        """Cameras whose newest cloud arrived within camera_timeout_s; stale clouds are dropped."""
        for buffer in self._buffers.values():
            while buffer and now_s - buffer[0].received_s > self.config.camera_timeout_s:
                buffer.popleft()
        return [name for name in self.cameras if self._buffers[name]]

    def take(self, now_s: float) -> SyncedSet | None:
        """The next set to fuse, or None (no camera live, or nothing new, or a set still gathering)."""
        live = self.live(now_s)
        references = sorted(
            (f for name in live for f in self._buffers[name]
             if self._last_reference is None or f.stamp_s > self._last_reference),
            key=lambda f: f.stamp_s, reverse=True,
        )  # fmt: skip
        partial, gathering = None, 0  # gathering: most cameras in a newer set still within max_wait_s
        for reference in references:
            candidate = self._match(reference, live)
            if len(candidate.frames) == len(self.cameras):
                return self._taken(candidate)
            if now_s - reference.received_s < self.config.max_wait_s:
                gathering = max(gathering, len(candidate.frames))
            elif len(candidate.frames) >= gathering and len(candidate.frames) > (len(partial.frames) if partial else 0):
                partial = candidate
        return None if partial is None else self._taken(partial)

    def _match(self, reference: Frame, live: list[str]) -> SyncedSet:
        frames, missing = {}, {}
        for name in live:
            nearest = min(self._buffers[name], key=lambda f: abs(f.stamp_s - reference.stamp_s))
            if abs(nearest.stamp_s - reference.stamp_s) <= self.config.sync_window_s:
                frames[name] = nearest
            else:
                missing[name] = f"no cloud within {self.config.sync_window_s:g} s of the set's stamp"
        return SyncedSet(reference.stamp_s, frames, missing)

    def _taken(self, synced: SyncedSet) -> SyncedSet:
        for name in self.cameras:
            if name not in synced.frames and name not in synced.missing:
                synced.missing[name] = f"silent for more than {self.config.camera_timeout_s:g} s"
        self._last_reference = max(f.stamp_s for f in synced.frames.values())
        return synced
