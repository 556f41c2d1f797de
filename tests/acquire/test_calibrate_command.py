"""walkweigh calibrate over a real pseudo-terminal, and the calibration it writes applied by acquire."""

import os
import threading

import pytest

from services.acquire.hardware import scale_calibration
from services.cli import main
from shared.config import load_settings


class _Indicator:
    """A raw-counts indicator on a pty: prints one count per line every 10 ms."""

    def __init__(self):
        self.master, slave = os.openpty()
        self.url = os.ttyname(slave)
        self._slave = slave
        self.counts = 0.0
        self._stop = threading.Event()
        self._t = threading.Thread(target=self._run, daemon=True)
        self._t.start()

    def _run(self):
        while not self._stop.wait(0.01):
            try:
                os.write(self.master, f"{self.counts:.1f}\r\n".encode())
            except OSError:
                return

    def close(self):
        self._stop.set()
        self._t.join(1)
        os.close(self.master)
        os.close(self._slave)


@pytest.fixture
def indicator():
    ind = _Indicator()
    yield ind
    ind.close()


def test_zero_then_span_writes_a_calibration_acquire_applies(tmp_path, indicator, capsys):
    config = tmp_path / "walkweigh.toml"
    config.write_text('[bus]\nfarm = "hof"\n')
    indicator.counts = 1000.0
    assert main(["calibrate", "zero", "--scale", indicator.url, "--seconds", "0.6", "--config", str(config)]) == 0
    indicator.counts = 3000.0
    assert main(["calibrate", "span", "--known-kg", "500", "--scale", indicator.url, "--seconds", "0.6",
                 "--config", str(config)]) == 0
    cal = scale_calibration(str(config))
    assert cal.offset_counts == pytest.approx(1000.0)
    assert cal.kg_per_count == pytest.approx(0.25)
    assert cal.zero_t is not None and cal.span_t is not None and cal.span_t >= cal.zero_t
    assert cal.to_kg(2200.0) == pytest.approx(300.0)
    # The rest of the configuration survives and still loads.
    assert load_settings(config, {}).bus.farm == "hof"


def test_span_before_zero_and_missing_mass_are_refused(tmp_path, indicator, capsys):
    config = tmp_path / "w.toml"
    assert main(["calibrate", "span", "--scale", indicator.url, "--config", str(config)]) == 2
    assert "--known-kg" in capsys.readouterr().err
    assert main(["calibrate", "span", "--known-kg", "500", "--scale", indicator.url, "--seconds", "0.3",
                 "--config", str(config)]) == 2
    assert "calibrate zero first" in capsys.readouterr().err
