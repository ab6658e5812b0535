"""draw_map writes a PNG of a map with one frame of vehicles and their goal paths."""

from __future__ import annotations

from flash_ros.cli.draw_map import main


def test_map_draw_png(tmp_path, shared_ngsim, capsys):
    out = tmp_path / 'i80.png'
    rc = main(['--site', 'i80', '--ngsim', str(shared_ngsim / 'i80' / 'i80_0400-0415_scene_200veh_10s.csv.gz'),
               '--frame', '180', '--out', str(out), '--panels', '2', '--xmax', '300'])
    assert rc == 0
    assert out.read_bytes()[:8] == b'\x89PNG\r\n\x1a\n' and out.stat().st_size > 20000
    text = capsys.readouterr().out
    assert "'agents': 200" in text and 'FOLLOW_LANE' in text


def test_map_draw_missing_file(tmp_path, capsys):
    assert main(['--site', 'us101', '--ngsim', str(tmp_path / 'none.txt'), '--out', str(tmp_path / 'x.png')]) == 2
    assert 'not found' in capsys.readouterr().err
