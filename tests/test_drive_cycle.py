"""Drive-cycle loading: the bundled SC03 and clear errors for bad files."""

import pytest

from plant.drive_cycle import DriveCycleError, MPH_TO_MPS, load_drive_cycle, sc03


def test_sc03_matches_its_provenance_figures():
    cycle = sc03()
    assert cycle.time_s[0] == 0 and cycle.time_s[-1] == 600 and len(cycle.time_s) == 601
    assert cycle.speed_mps.max() / MPH_TO_MPS == pytest.approx(54.8)
    distance_mi = cycle.speed_mps.sum() / MPH_TO_MPS / 3600.0  # 1-s samples
    assert distance_mi == pytest.approx(3.5795, abs=2e-3)
    first_motion = next(t for t, v in zip(cycle.time_s, cycle.speed_mps) if v > 0)
    assert first_motion == 19


def write(tmp_path, text):
    path = tmp_path / "cycle.csv"
    path.write_text(text)
    return path


@pytest.mark.parametrize("text, fragment", [
    ("t,speed_mph\n0,0\n1,2\n", "missing column 'time_s'"),
    ("time_s,velocity\n0,0\n1,2\n", "missing speed column"),
    ("time_s,speed_mph\n0,0\n2,1\n1,2\n", "line 4: time 1.0 s does not increase"),
    ("time_s,speed_mph\n0,0\n1,-3\n", "line 3: negative speed"),
    ("time_s,speed_mph\n0,0\n1,nan\n", "line 3: non-finite"),
    ("time_s,speed_mph\n0,0\n1,fast\n", "line 3: not a number"),
    ("", "empty file"),
])
def test_bad_cycles_are_refused_with_the_line(tmp_path, text, fragment):
    path = write(tmp_path, text)
    with pytest.raises(DriveCycleError) as err:
        load_drive_cycle(path)
    assert fragment in str(err.value) and str(path) in str(err.value)


def test_other_units_convert(tmp_path):
    cycle = load_drive_cycle(write(tmp_path, "time_s,speed_kph\n0,0\n1,36\n"))
    assert cycle.speed_at(1.0) == pytest.approx(10.0)
    assert cycle.speed_at(0.5) == pytest.approx(5.0)
