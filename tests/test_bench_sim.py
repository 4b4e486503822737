"""`stainbake bench sim` prints what issue 22 asks: ns per particle and ps per neighbour visit,
the bytes floor, Warp's own SPH example as the peer baseline, and one CPU thread against all."""

import re

from benchmarks import bench_sim


def test_bench_sim_reports_visits_the_peer_and_the_threads(tmp_path):
    out = tmp_path / "sim.md"
    assert bench_sim.run(["--devices", "cpu", "--sizes", "4096", "--repeats", "2", "--out", str(out)]) == 0
    text = out.read_text()
    head = [l for l in text.splitlines() if l.startswith("| cpu | ")][0].split("|")
    ns, ps = float(head[6]), float(head[7])
    neighbours = float(head[3])
    assert 5 < neighbours < 60 and ns > 0
    assert abs(ps - ns * 1e3 / neighbours) < 0.01 * ps + 1         # ps per visit = ns per particle / visits
    peer = re.search(r"\| cpu \| (\d+) \| ([\d.]+) \| ([\d.]+) \| ([\d.]+) \| (\d+) \|", text.split("Peer baseline")[1])
    assert peer and int(peer.group(1)) > 10000 and float(peer.group(3)) > 0
    assert "1 thread | all threads | ratio" in text and "| 4096 | 16384 |" in text
