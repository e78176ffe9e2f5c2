"""The physical bounds table: every key has one, the paper profile lies inside it."""

from navjax import params


def test_every_key_has_bounds_and_paper_lies_inside():
    assert set(params.BOUNDS) == set(params.FIELDS)
    for s in params.TABLE:
        lo, hi = params.BOUNDS[f"{s.section}__{s.key}"]
        assert 0 < lo < hi
        if s.default != 0 or s.positive:
            assert lo <= s.default <= hi, (s.key, s.default)


def test_bounds_si_converts_units():
    lo, hi = params.bounds_si("imu__gyro_arw_deg_per_sqrt_h")
    p = params.from_datasheet({"imu": {"gyro_arw_deg_per_sqrt_h": 1e-3}})
    assert abs(lo - float(p["imu__gyro_arw_deg_per_sqrt_h"])) < 1e-18
    assert hi > lo
