"""The segment service's reference weights follow store's answers over a long run."""

import pytest

from services.segment.service import ReferenceCache


def test_an_answer_is_used_for_max_age_then_asked_again():
    answers = {"a": [None, 612.0, 598.0]}  # no weighing yet, then her first, then more
    asked: list[str] = []

    def ask(tag):
        asked.append(tag)
        return answers[tag][len([t for t in asked if t == tag]) - 1]

    now = [0.0]
    refs = ReferenceCache(ask, max_age_s=300.0, clock=lambda: now[0])
    assert refs("a") is None
    now[0] = 299.0
    assert refs("a") is None and asked == ["a"]  # within a crossing: one query
    now[0] = 300.0
    assert refs("a") == 612.0  # a cow without a reference gets the one her lone pass gave
    now[0] = 3 * 3600.0
    assert refs("a") == 598.0 and asked == ["a", "a", "a"]  # the next milking: her latest


def test_max_age_must_be_positive():
    with pytest.raises(ValueError, match="max_age_s"):
        ReferenceCache(lambda tag: None, max_age_s=0.0)
