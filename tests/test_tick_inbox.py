"""TickInbox (common/tick_inbox.py): which tick's packet arrived, or will not.

A tick is resolved by its packet, by a relay notice, or by any later tick; ``take``
consumes one tick (the lockstep Cloud), ``take_all`` every arrived packet up to a tick
(Ba, late ones included); a packet for a consumed tick is stale, a second copy of a
pending tick is a duplicate.
"""

from __future__ import annotations

from cloudwing.common.tick_inbox import TickInbox


def test_a_tick_is_resolved_by_its_packet_a_notice_or_a_later_tick():
    box = TickInbox()
    assert not box.resolved(0) and box.newest == -1
    box.add_packet(0, "p0")
    assert box.resolved(0) and not box.resolved(1)
    box.add_notice(1, "dropped")
    assert box.resolved(1) and not box.resolved(2) and box.newest == 1
    box.add_packet(5, "p5")                           # 2, 3, 4 will never come now
    assert all(box.resolved(k) for k in (2, 3, 4, 5)) and not box.resolved(6)
    assert box.newest == 5


def test_newest_does_not_move_back_for_a_reordered_packet():
    box = TickInbox()
    box.add_packet(7, "p7")
    box.add_packet(3, "p3")
    box.add_notice(2, "delayed")
    assert box.newest == 7


def test_take_returns_the_tick_and_forgets_everything_up_to_it():
    box = TickInbox()
    for t in (0, 1, 2, 4):
        box.add_packet(t, f"p{t}")
    box.add_notice(3, "corrupted")
    assert box.take(2) == "p2"
    # ticks 0 and 1 were never taken: they are not lost, they are stale
    assert box.stale == ["p0", "p1"]
    assert box.consumed == 2
    assert box.take(3) is None                        # the notice said it will not come
    assert box.notices == {} and box.consumed == 3
    assert box.take(4) == "p4"
    assert box.packets == {} and box.take(5) is None and box.consumed == 5


def test_a_packet_for_a_consumed_tick_is_stale_not_pending():
    box = TickInbox()
    box.take(4)
    box.add_packet(3, "late3")
    box.add_packet(4, "late4")
    box.add_notice(4, "dropped")                      # a notice for the past is ignored
    assert box.stale == ["late3", "late4"]
    assert box.packets == {} and box.notices == {}
    assert box.newest == -1                           # a stale packet resolves nothing new
    assert not box.resolved(5)


def test_a_second_copy_of_a_pending_tick_is_counted_and_dropped():
    box = TickInbox()
    box.add_packet(2, "first")
    box.add_packet(2, "copy")
    box.add_packet(2, "copy again")
    assert box.duplicates == 2
    assert box.take(2) == "first"


def test_take_all_gives_stale_then_every_arrived_tick_in_order():
    box = TickInbox()
    box.take(1)
    box.add_packet(0, "late0")                        # stale: tick 0 already consumed
    for t in (5, 3, 2, 9):
        box.add_packet(t, f"p{t}")
    box.add_notice(4, "dropped")
    out = box.take_all(5)
    assert out == ["late0", "p2", "p3", "p5"]
    assert box.stale == [] and box.consumed == 5
    assert box.notices == {} and list(box.packets) == [9]
    assert box.take_all(5) == []                      # each packet is given once
    box.add_packet(4, "late4")                        # came after tick 5 was consumed
    assert box.take_all(9) == ["late4", "p9"]


def test_consumed_never_moves_back():
    box = TickInbox()
    box.take(6)
    assert box.take(2) is None
    assert box.consumed == 6
    box.take_all(3)
    assert box.consumed == 6
    box.add_packet(5, "late5")
    assert box.stale == ["late5"]
