"""mavio.gcbooks: the collector's collections counted by generation, from start() to stop()."""
import gc

from mavio.gcbooks import GcBooks


def _cycle():
    a = []
    a.append(a)          # garbage only the cyclic collector can free


def test_counts_collections_by_generation_between_start_and_stop():
    books = GcBooks()
    gc.collect()
    assert books.count == [0, 0, 0]          # nothing before start()
    books.start()
    try:
        _cycle()
        gc.collect(0)
        gc.collect(1)
        gc.collect(2)
        gc.collect(2)
        assert books.count[0] >= 1 and books.count[1] >= 1 and books.count[2] >= 2, books.count
        assert books.seconds[2] > 0.0 and 0.0 < books.longest_s <= sum(books.seconds)
    finally:
        books.stop()
    seen = list(books.count)
    gc.collect()
    assert books.count == seen                # nothing after stop()
    assert books not in gc.callbacks and books._callback not in gc.callbacks
    line = books.summary()
    assert line.startswith(f"{sum(seen)} collections, ") and f"gen2 {seen[2]} (" in line, line


def test_start_twice_registers_once():
    books = GcBooks()
    books.start()
    books.start()
    try:
        assert gc.callbacks.count(books._callback) == 1
        gc.collect(2)
        assert books.count[2] == 1
    finally:
        books.stop()
        books.stop()
