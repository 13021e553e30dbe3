"""The basis count is given or chosen automatically: the smallest candidate count meeting the tolerance."""

import pytest

from dmpd.learn import AUTO_BASIS_COUNTS, learn
from dmpd.testing.synthetic import synthetic_demonstration


def test_auto_count_is_the_smallest_meeting_the_tolerance():
    demo, _ = synthetic_demonstration("zigzag", seed=31)
    m = learn(demo, "z", tolerance=3e-4)
    count = m.n_bases
    assert m.fit["rmse"] <= 3e-4
    smaller = [c for c in AUTO_BASIS_COUNTS if c < count]
    assert smaller, "the zigzag needs more than the smallest candidate"
    assert learn(demo, "z", n_bases=smaller[-1]).fit["rmse"] > 3e-4


def test_looser_tolerance_uses_fewer_bases():
    demo, _ = synthetic_demonstration("s_curve", seed=32)
    tight = learn(demo, "s", tolerance=1.5e-4)
    loose = learn(demo, "s", tolerance=2e-3)
    assert loose.n_bases < tight.n_bases


@pytest.mark.parametrize("count", [3, 9, 20])
def test_given_count_is_used(count):
    demo, _ = synthetic_demonstration("parabola", seed=33)
    m = learn(demo, "p", n_bases=count)
    assert m.n_bases == count and m.basis.size == count


def test_more_bases_fit_better_up_to_noise():
    demo, _ = synthetic_demonstration("parabola", seed=34)
    errs = [learn(demo, "p", n_bases=n).fit["rmse"] for n in (3, 9, 20)]
    assert errs[0] > errs[1] > errs[2]
