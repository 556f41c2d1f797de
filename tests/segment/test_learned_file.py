"""The segment service keeps what it learned of its scale in the data folder, across restarts."""

import dataclasses
import json
import logging
from collections import Counter

from services.segment.service import _resume, learned_file
from services.segment.stream import read_learned_file, write_learned_file
from shared.config import BusSettings, SegmentSettings, Settings, StoreSettings

STATE = {"version": 1, "read_phases": [0.46, 0.5], "lone_swing": [[0.03, 0.06]],
         "lone_pace": [0.45, 0.6], "lone_below_kg": {"982000001088420": 540.0}}


class _Health:
    def __init__(self):
        self.counters = Counter()

    def count(self, name, n=1):
        self.counters[name] += n


def test_the_file_is_per_farm_and_scale_in_the_data_folder_unless_turned_off(tmp_path):
    s = Settings(bus=BusSettings(farm="hof", scale="west"), store=StoreSettings(data_dir=str(tmp_path)))
    assert learned_file(s) == tmp_path / "segmenter-hof-west.json"
    off = dataclasses.replace(s, segment=SegmentSettings(keep_learned=False))
    assert learned_file(off) is None


def test_a_kept_state_is_resumed_and_written_whole(tmp_path, caplog):
    path = tmp_path / "sub" / "segmenter-demo-scale1.json"
    health = _Health()
    assert _resume(path, health) is None  # a new scale: nothing kept yet
    write_learned_file(path, STATE)
    assert [p.name for p in path.parent.iterdir()] == [path.name]  # no temporary left
    assert json.loads(path.read_text()) == STATE == read_learned_file(path)
    with caplog.at_level(logging.INFO, logger="walkweigh.segment"):
        assert _resume(path, health) == STATE
    assert "2 read phase(s), 1 swing(s)" in caplog.text and not health.counters


def test_a_bad_file_is_set_aside_told_and_counted_and_learning_starts_afresh(tmp_path, caplog):
    path = tmp_path / "segmenter-demo-scale1.json"
    path.write_text('{"version": 1, "read_phases": [0.4], "lone_swing": [[0.03]]')  # cut short
    health = _Health()
    with caplog.at_level(logging.WARNING, logger="walkweigh.segment"):
        assert _resume(path, health) is None
    assert health.counters["learned_state_rejected"] == 1
    assert not path.exists() and (tmp_path / (path.name + ".rejected")).exists()
    assert "not a segmenter learned-state file" in caplog.text and "learning the scale afresh" in caplog.text
