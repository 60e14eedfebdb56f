"""The road: the committed net, its rebuild with netconvert, and the geometry read from it."""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import pytest
import sumolib

from ego_sim import cli, paths
from ego_sim.errors import UserError
from ego_sim.traffic.net import (
    EDGE_FILE,
    NET_FILE,
    NODE_FILE,
    SOURCES,
    VTYPE_FILE,
    check_lanes,
    edge_file,
    ensure_net,
    is_stale,
    net_file,
    read_road,
)

LENGTH_M = 3000.0
LANE_WIDTH_M = 3.2


@pytest.fixture
def net_dir(tmp_path: Path) -> Path:
    """A copy of sumo_net/'s sources (no built net) in tmp_path."""
    for name in (*SOURCES, edge_file(3), VTYPE_FILE):
        shutil.copy(paths.SUMO_NET_DIR / name, tmp_path / name)
    return tmp_path


@pytest.mark.parametrize("n_lanes", [2, 3])
def test_committed_net_is_one_straight_one_way_edge(n_lanes: int) -> None:
    net = sumolib.net.readNet(str(paths.SUMO_NET_DIR / net_file(n_lanes)))
    edges = net.getEdges(withInternal=False)
    assert len(edges) == 1
    edge = edges[0]
    # one direction only: no edge back from the end node to the start node
    assert edge.getToNode().getOutgoing() == []
    assert edge.getFromNode().getIncoming() == []
    assert edge.getID() == "road"  # the route in vtypes.add.xml names it
    lanes = edge.getLanes()
    assert len(lanes) == n_lanes
    for lane in lanes:
        (x0, y0), (x1, y1) = lane.getShape()
        assert x1 - x0 == pytest.approx(LENGTH_M)  # along +x
        assert y1 == pytest.approx(y0)
        assert lane.getLength() == pytest.approx(LENGTH_M)
        assert lane.getWidth() == pytest.approx(LANE_WIDTH_M)
    # lane 0 is the right lane: with travel along +x, "right" is lower y
    ys = [lane.getShape()[0][1] for lane in lanes]
    assert ys == sorted(ys)


def test_the_three_lane_road_is_the_two_lane_road_with_a_lane_more() -> None:
    two = read_road(paths.SUMO_NET_DIR / net_file(2))
    three = read_road(paths.SUMO_NET_DIR / net_file(3))
    assert three.n_lanes == 3
    assert (three.edge_id, three.x_start_m, three.x_end_m, three.lane_width_m) == (
        two.edge_id,
        two.x_start_m,
        two.x_end_m,
        two.lane_width_m,
    )
    for lane in range(3):
        assert three.lane_of(three.lane_center_y_m[lane]) == lane
    assert three.lane_borders_y_m(1) == pytest.approx((three.lane_borders_y_m(0)[1], three.lane_borders_y_m(2)[0]))


def test_the_three_lane_net_is_what_its_sources_build(net_dir: Path) -> None:
    assert is_stale(net_dir, lanes=3)
    built = ensure_net(net_dir=net_dir, lanes=3)
    assert built == net_dir / net_file(3)
    assert read_road(built) == read_road(paths.SUMO_NET_DIR / net_file(3))
    assert not is_stale(net_dir, lanes=3)
    assert is_stale(net_dir, lanes=2)  # each road has its own net


def test_unknown_lane_count_is_a_user_error() -> None:
    assert check_lanes(3) == 3
    with pytest.raises(UserError, match="no road with 4 lanes"):
        check_lanes(4)
    with pytest.raises(UserError, match="no road with 4 lanes"):
        ensure_net(lanes=4)


def test_read_road_matches_the_lane_shapes() -> None:
    road = read_road(paths.SUMO_NET_DIR / NET_FILE)
    net = sumolib.net.readNet(str(paths.SUMO_NET_DIR / NET_FILE))
    shapes_y = [lane.getShape()[0][1] for lane in net.getEdge(road.edge_id).getLanes()]
    assert road.lane_center_y_m == pytest.approx(tuple(shapes_y))
    assert road.lane_width_m == pytest.approx(LANE_WIDTH_M)
    assert (road.x_start_m, road.x_end_m) == pytest.approx((0.0, LENGTH_M))
    assert road.length_m == pytest.approx(LENGTH_M)
    assert road.n_lanes == 2
    # adjacent lanes touch: the left border of lane 0 is the right border of lane 1
    assert road.lane_borders_y_m(0)[1] == pytest.approx(road.lane_borders_y_m(1)[0])
    assert road.lane_of(road.lane_center_y_m[0]) == 0
    assert road.lane_of(road.lane_center_y_m[1]) == 1


def test_committed_net_is_what_the_sources_build(net_dir: Path) -> None:
    built = ensure_net(net_dir=net_dir)
    assert built == net_dir / NET_FILE
    assert read_road(built) == read_road(paths.SUMO_NET_DIR / NET_FILE)
    fresh = sumolib.net.readNet(str(built)).getEdges()[0].getLanes()
    committed = sumolib.net.readNet(str(paths.SUMO_NET_DIR / NET_FILE)).getEdges()[0].getLanes()
    assert [lane.getShape() for lane in fresh] == [lane.getShape() for lane in committed]


def test_net_is_rebuilt_only_when_a_source_is_newer(net_dir: Path) -> None:
    assert is_stale(net_dir)
    out = ensure_net(net_dir=net_dir)
    assert not is_stale(net_dir)
    built_ns = out.stat().st_mtime_ns
    assert ensure_net(net_dir=net_dir).stat().st_mtime_ns == built_ns  # up to date: untouched
    source_ns = (net_dir / EDGE_FILE).stat().st_mtime_ns
    checkout_ns = source_ns - 10_000_000  # a fresh clone: written 10 ms before a source
    os.utime(out, ns=(checkout_ns, checkout_ns))
    assert not is_stale(net_dir)
    older_ns = source_ns - 5_000_000_000
    os.utime(out, ns=(older_ns, older_ns))  # the net is now older than a source
    assert is_stale(net_dir)
    assert ensure_net(net_dir=net_dir).stat().st_mtime_ns > older_ns
    assert not is_stale(net_dir)
    os.utime(out, ns=(built_ns, built_ns))
    assert ensure_net(force=True, net_dir=net_dir).stat().st_mtime_ns != built_ns


def test_netconvert_failure_is_a_user_error_with_the_tools_message(net_dir: Path) -> None:
    (net_dir / NODE_FILE).write_text('<nodes><node id="start" x="0" y="0"/></nodes>\n')  # "end" is missing
    with pytest.raises(UserError, match="netconvert failed") as info:
        ensure_net(net_dir=net_dir)
    assert "end" in info.value.message  # netconvert names the unknown node
    assert not (net_dir / NET_FILE).exists()
    assert not list(net_dir.glob(".road.*"))  # no temporary file left behind


def test_missing_net_is_a_user_error(tmp_path: Path) -> None:
    with pytest.raises(UserError, match="not found"):
        read_road(tmp_path / NET_FILE)


def test_cli_net_rebuilds_and_says_where(
    net_dir: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.setattr(paths, "SUMO_NET_DIR", net_dir)
    assert cli.main(["net"]) == 0
    out = capsys.readouterr().out
    assert f"wrote {net_dir / NET_FILE}" in out
    assert f"wrote {net_dir / net_file(3)}" in out
    assert "2 lanes 3.2 m wide" in out
    assert "3 lanes 3.2 m wide" in out
    assert cli.main(["net"]) == 0
    assert "up to date" in capsys.readouterr().out
    assert cli.main(["net", "--force"]) == 0
    assert "wrote" in capsys.readouterr().out


def test_cli_net_failure_is_one_line_and_status_2(
    net_dir: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.setattr(paths, "SUMO_NET_DIR", net_dir)
    (net_dir / EDGE_FILE).write_text("<edges><edge id='road' from='start' to='nowhere'/></edges>\n")
    assert cli.main(["net"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("ego-sim net: ")
    assert "netconvert failed" in err
    assert err.count("\n") == 1
