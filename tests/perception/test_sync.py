"""The approximate-time synchroniser of the perception node, driven with synthetic stamps (no ROS)."""

import numpy as np
import pytest

from toolgen_common.validation import ConfigError
from toolgen_perception.config import StreamConfig
from toolgen_perception.sync import CloudSynchroniser

CAMERAS = ["cam0", "cam1", "cam2"]


def stream(rates_hz, duration_s, seed=0, latency_s=0.0):
    """(receive time, camera, stamp) of cameras at the given rates with random phases, in arrival order."""
    rng = np.random.default_rng(seed)
    events = []
    for name, rate in zip(CAMERAS, rates_hz, strict=True):
        for stamp in np.arange(rng.uniform(0, 1 / rate), duration_s, 1 / rate):
            events.append((stamp + latency_s + rng.uniform(0, 0.01), name, stamp))
    return sorted(events)


@pytest.mark.parametrize("rates", [(30, 30, 30), (30, 15, 5)])
def test_every_set_at_camera_rates_is_complete_and_within_the_window(rates):
    config = StreamConfig(fuse_rate_hz=2.0, sync_window_s=0.2)
    sync, sets, events = CloudSynchroniser(CAMERAS, config), [], stream(rates, 10.0)
    next_tick = 0.0
    for received, name, stamp in events:
        while received >= next_tick:
            synced = sync.take(next_tick)
            if synced is not None:
                sets.append(synced)
            next_tick += 1 / config.fuse_rate_hz
        sync.add(name, stamp, received, payload=stamp)
    assert len(sets) >= 18  # 2 Hz for 10 s, less the start
    for synced in sets:
        assert sorted(synced.frames) == CAMERAS and not synced.missing
        stamps = [f.stamp_s for f in synced.frames.values()]
        assert max(stamps) - min(stamps) <= 2 * config.sync_window_s
        assert all(abs(s - synced.reference_stamp_s) <= config.sync_window_s for s in stamps)
    references = [s.reference_stamp_s for s in sets]
    assert references == sorted(set(references))  # each set newer than the last


def test_at_start_up_the_first_set_waits_for_a_camera_not_heard_yet():
    sync = CloudSynchroniser(CAMERAS, StreamConfig(max_wait_s=1.0))
    sync.add("cam0", 1.0, 1.0, "a")
    sync.add("cam1", 1.0, 1.0, "b")
    assert sync.take(1.05) is None
    sync.add("cam2", 1.0, 1.1, "c")
    assert sorted(sync.take(1.15).frames) == CAMERAS


def test_a_late_cloud_is_waited_for_instead_of_fusing_part_of_the_set():
    sync = CloudSynchroniser(CAMERAS, StreamConfig(max_wait_s=1.0))
    sync.add("cam0", 10.0, 10.01, "a")
    sync.add("cam1", 10.0, 10.02, "b")
    sync.add("cam2", 9.0, 9.05, "old")  # cam2 is live but its cloud of the new set is late
    assert sync.take(10.1) is None  # waiting for cam2
    sync.add("cam2", 10.0, 11.5, "c")  # 1.5 s late under load
    synced = sync.take(11.6)
    assert {n: f.payload for n, f in synced.frames.items()} == {"cam0": "a", "cam1": "b", "cam2": "c"}
    assert sync.take(11.7) is None  # nothing new since


def test_a_camera_that_never_matches_does_not_stall_a_continuous_stream():
    sync = CloudSynchroniser(CAMERAS, StreamConfig(max_wait_s=0.5, sync_window_s=0.05))
    taken = []
    for k in range(300):  # 10 s at 30 Hz; cam2's clock runs 3 s behind
        t = k / 30
        for name, offset in (("cam0", 0.0), ("cam1", 0.0), ("cam2", -3.0)):
            sync.add(name, t + offset, t + 0.005, name)
        if k % 15 == 0:
            taken += [s for s in [sync.take(t + 0.01)] if s is not None]
    assert len(taken) >= 15  # about every 0.5 s, after the first max_wait_s
    assert all(sorted(s.frames) == ["cam0", "cam1"] and "cam2" in s.missing for s in taken)


def test_a_camera_that_never_matches_is_left_out_after_max_wait_and_named():
    sync = CloudSynchroniser(CAMERAS, StreamConfig(max_wait_s=0.5, sync_window_s=0.1))
    sync.add("cam0", 10.0, 10.0, "a")
    sync.add("cam1", 10.02, 10.0, "b")
    sync.add("cam2", 7.0, 10.0, "skewed")  # its clock is 3 s behind
    assert sync.take(10.2) is None
    synced = sync.take(10.6)
    assert sorted(synced.frames) == ["cam0", "cam1"]
    assert "no cloud within 0.1 s" in synced.missing["cam2"]
    sync.add("cam0", 11.0, 11.0, "a2")
    sync.add("cam1", 11.01, 11.0, "b2")
    sync.add("cam2", 14.0, 11.0, "ahead")  # now 3 s ahead: newest stamp, but alone
    synced = sync.take(11.6)
    assert sorted(synced.frames) == ["cam0", "cam1"]  # the set with most cameras, not the newest stamp


def test_a_silent_camera_is_dropped_after_the_timeout_and_reported():
    sync = CloudSynchroniser(CAMERAS, StreamConfig(camera_timeout_s=1.0))
    for name in CAMERAS:
        sync.add(name, 5.0, 5.0, name)
    assert sorted(sync.take(5.1).frames) == CAMERAS
    sync.add("cam0", 6.5, 6.5, "a2")
    sync.add("cam1", 6.5, 6.5, "b2")
    assert sync.live(6.6) == ["cam0", "cam1"]  # cam2's last cloud is 1.6 s old: stale, dropped
    assert sync.take(6.6) is None  # a set without cam2 waits max_wait_s for it
    synced = sync.take(7.5)
    assert sorted(synced.frames) == ["cam0", "cam1"]
    assert "silent for more than 1 s" in synced.missing["cam2"]
    assert sync.live(10.0) == [] and sync.take(10.0) is None


def test_buffers_are_bounded_and_bad_settings_rejected():
    sync = CloudSynchroniser(CAMERAS, StreamConfig(buffer_depth=4))
    for k in range(100):
        sync.add("cam0", float(k), float(k), k)
    assert len(sync._buffers["cam0"]) == 4
    with pytest.raises(KeyError, match="unknown camera 'cam9'"):
        sync.add("cam9", 0.0, 0.0, None)
    bad_settings = (
        {"fuse_rate_hz": 0.0},
        {"sync_window_s": -1.0},
        {"buffer_depth": 0},
        {"camera_timeout_s": float("nan")},
    )
    for bad in bad_settings:
        with pytest.raises(ConfigError):
            StreamConfig(**bad)
