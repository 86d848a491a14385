from __future__ import annotations

from adaptive_lio_sam.core.stamp_pairing import ExactStampPairer


def test_pairs_in_either_order_and_only_on_exact_stamps():
    p = ExactStampPairer(max_pending=5)
    assert p.add_first(10, "cloud10") is None
    assert p.add_second(11, "meta11") is None          # 1 ns apart: not a pair
    assert p.add_second(10, "meta10") == ("cloud10", "meta10")
    assert p.add_first(11, "cloud11") == ("cloud11", "meta11")
    assert p.n_paired == 2 and p.n_waiting == 0


def test_memory_is_bounded_and_losses_counted():
    p = ExactStampPairer(max_pending=3)
    for k in range(10):
        p.add_first(k, k)                               # partners never come
    assert p.n_waiting == 3 and p.n_unpaired == 7
    assert p.unpaired_stamps[-1] == 6
    assert p.add_second(9, "m") == (9, "m")             # the newest still pairs
