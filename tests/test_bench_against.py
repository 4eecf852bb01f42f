"""scripts/bench_against.py reads the benches' markdown tables into figures keyed by table,
row and column, so that two runs' figures pair up."""

import os
import sys

sys.path.insert(0, os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "scripts"))

from bench_against import figures  # noqa: E402

RUN = """## Transports (fried rice)

Reference: CartPole-v1 (gym.make) {cartpole} steps/s in this run. flow {flow} (0.05x).

| cells | rigid, one pan steps/s | flow cost vs rigid |
|---|---|---|
| 317 | {rigid} | 4.7x |
"""


def test_a_sentence_quoting_a_reference_figure_keeps_the_tables_key():
    first = figures(RUN.format(cartpole="170,512", flow="8,120", rigid="68,903"))
    second = figures(RUN.format(cartpole="91,004", flow="7,990", rigid="70,241"))
    assert first.keys() == second.keys() and len(first) == 2
    (heading,) = {key[0] for key in first}
    assert heading.startswith("Reference: CartPole-v# (gym.make) # steps/s")
    assert first[(heading, "317", "rigid, one pan steps/s")] == 68903.0
    assert second[(heading, "317", "rigid, one pan steps/s")] == 70241.0
    assert first[(heading, "317", "flow cost vs rigid")] == 4.7


def test_tables_under_different_text_stay_apart():
    out = figures("one env\n\n| row | a |\n|---|---|\n| x | 1 |\n\nB=16\n\n| row | a |\n|---|---|\n| x | 2 |\n")
    assert out == {("one env", "x", "a"): 1.0, ("B=#", "x", "a"): 2.0}
