"""The physical bounds table: every key has one, the paper profile lies inside it."""

from navjax import params


def test_every_key_has_bounds_and_paper_lies_inside():
    assert set(params.BOUNDS) == set(params.FIELDS)
    for s in params.TABLE:
        name = f"{s.section}__{s.key}"
        lo, hi = params.BOUNDS[name]
        # a signed key (a lever arm) may be either side of 0; every other key is a positive scale
        assert lo < hi and (lo < 0 < hi if name in params.SIGNED else 0 < lo)
        if s.default != 0 or s.positive:
            assert lo <= s.default <= hi, (s.key, s.default)


def test_bounds_si_converts_units():
    lo, hi = params.bounds_si("imu__gyro_arw_deg_per_sqrt_h")
    p = params.from_datasheet({"imu": {"gyro_arw_deg_per_sqrt_h": 1e-3}})
    assert abs(lo - float(p["imu__gyro_arw_deg_per_sqrt_h"])) < 1e-18
    assert hi > lo
