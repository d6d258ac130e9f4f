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


@pytest.mark.parametrize("name, length, last, distance_mi, max_mph", [
    ("sc03", 596, 600, 3.5795, 54.8), ("udds", 1369, 1369, 7.451, 56.7),
    ("hwfet", 765, 765, 10.257, 59.9), ("us06", 596, 600, 8.008, 80.3),
])
def test_bundled_cycles_match_their_provenance(name, length, last, distance_mi, max_mph):
    from plant.drive_cycle import resolve_cycle
    cycle = resolve_cycle(name)
    assert cycle.length_s == length and cycle.duration_s == last and cycle.run_length_s() == length
    assert cycle.speed_mps.sum() / MPH_TO_MPS / 3600.0 == pytest.approx(distance_mi, abs=2e-3)
    assert cycle.speed_mps.max() / MPH_TO_MPS == pytest.approx(max_mph)
    assert resolve_cycle(name.upper()) == cycle


def test_run_length_past_the_end_is_an_error_not_a_hold(tmp_path):
    from plant.drive_cycle import resolve_cycle
    cycle = resolve_cycle("sc03")
    assert cycle.run_length_s(600) == 600
    with pytest.raises(DriveCycleError, match="runs past the end of cycle SC03"):
        cycle.run_length_s(601)
    short = load_drive_cycle(write(tmp_path, "time_s,speed_mps\n0,0\n30,5\n"))
    assert short.run_length_s() == 30 and short.name == "cycle"


def test_content_hash_tells_cycles_apart(tmp_path):
    a = load_drive_cycle(write(tmp_path, "time_s,speed_mps\n0,0\n30,5\n"))
    b = load_drive_cycle(write(tmp_path, "time_s,speed_mps\n0,0\n30,6\n"))
    assert a.sha256 != b.sha256 and a != b


@pytest.mark.parametrize("text, fragment", [
    ("time_s,speed_mph,speed_kph\n0,0,0\n1,1,1\n", "ambiguous header"),
    ("\ufefftime_s,speed_mph\n0,0\n1,2\n", None),  # a UTF-8 BOM is fine
])
def test_header_edge_cases(tmp_path, text, fragment):
    path = tmp_path / "c.csv"
    path.write_bytes(text.encode("utf-8"))
    if fragment is None:
        assert load_drive_cycle(path).duration_s == 1
    else:
        with pytest.raises(DriveCycleError, match=fragment):
            load_drive_cycle(path)


def test_non_utf8_file_is_refused(tmp_path):
    path = tmp_path / "latin.csv"
    path.write_bytes("time_s,speed_mph\n0,0\n1,2 \xe9\n".encode("latin-1"))
    with pytest.raises(DriveCycleError, match="not a UTF-8 text file"):
        load_drive_cycle(path)
