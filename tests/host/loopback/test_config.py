"""LoopbackConfig validation and sim:// URL parsing."""

from __future__ import annotations

import pytest

from host.loopback import DEFAULT_PATH, LoopbackConfig, config_from_url


def test_defaults_are_the_papers_scenario():
    cfg = LoopbackConfig()
    assert cfg.beacons == [(-3.0, -3.0), (0.0, 0.0), (3.0, -3.0)]
    assert cfg.addresses == [1, 2, 3] and cfg.headings_deg == [0.0, 0.0, 0.0]
    assert cfg.path == DEFAULT_PATH


def test_the_default_path_is_the_studys():
    from host.scene import DEFAULT_PATH as study

    assert DEFAULT_PATH == study


def test_url_with_every_key():
    cfg = config_from_url(
        "sim://?nodes=2&beacons=0,0;4,0&headings=10,-20&path=static:1,2&speed=0.25&noise=3"
        "&faults=silent=5@1s+2s,corrupt=0.01&seed=7&micropython=1&addresses=5,9&baud=57600"
        "&ppm=0&echo=1"
    )
    assert cfg.nodes == 2 and cfg.beacons == [(0.0, 0.0), (4.0, 0.0)]
    assert cfg.headings_deg == [10.0, -20.0] and cfg.path == "static:1,2"
    assert cfg.speed == 0.25 and cfg.noise == 3.0 and cfg.seed == 7
    assert cfg.faults == "silent=5@1s+2s,corrupt=0.01"  # '+' stays a plus
    assert cfg.micropython and cfg.echo and cfg.addresses == [5, 9]
    assert cfg.baud == 57600 and cfg.clock_ppm == 0.0


def test_bare_url_and_inferred_node_count():
    assert config_from_url("sim://").nodes == 3
    assert config_from_url("sim://?beacons=0,0;1,0;2,1;3,3").nodes == 4
    assert config_from_url("sim://?nodes=5").addresses == [1, 2, 3, 4, 5]


def test_overrides():
    assert config_from_url("sim://?seed=1", virtual_time=True).virtual_time


@pytest.mark.parametrize(
    ("url", "words"),
    [
        ("serial:///dev/ttyS0", "not a sim:// URL"),
        ("sim://host?nodes=1", "nothing before"),
        ("sim://?colour=red", "unknown key 'colour'"),
        ("sim://?nodes=three", "nodes=three"),
        ("sim://?nodes=0", "1..254"),
        ("sim://?path=square:1", "square"),
        ("sim://?path=circle:0,0", "circle"),
        ("sim://?faults=explode=1", "unknown fault"),
        ("sim://?faults=silent=9", "no node at address 9"),
        ("sim://?beacons=1,1;1,1", "same position"),
        ("sim://?beacons=1;2", "bad position"),
        ("sim://?nodes=2&headings=1,2,3", "headings"),
        ("sim://?addresses=1,1,2", "distinct"),
        ("sim://?speed=nan", "finite"),
        ("sim://?micropython=maybe", "micropython=maybe"),
        ("sim://?baud=-1", "baud"),
    ],
)
def test_bad_urls_raise_one_clear_line(url, words):
    with pytest.raises(ValueError) as err:
        config_from_url(url)
    assert words in str(err.value) and "\n" not in str(err.value)


def test_dict_round_trip():
    cfg = LoopbackConfig(nodes=2, seed=4, faults="drop=0.1")
    assert LoopbackConfig.from_dict(cfg.to_dict()) == cfg
