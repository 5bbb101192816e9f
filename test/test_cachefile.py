"""The per-user cache folder and its atomic JSON write (monet_ros/cachefile.py)."""
import json

from monet_ros import cachefile


def test_the_folder_follows_xdg_cache_home_else_home(monkeypatch, tmp_path):
    monkeypatch.setenv('XDG_CACHE_HOME', str(tmp_path / 'xdg'))
    assert cachefile.default_cache_dir('promote') == tmp_path / 'xdg' / 'monet_ros' / 'promote'
    monkeypatch.delenv('XDG_CACHE_HOME')
    monkeypatch.setenv('HOME', str(tmp_path / 'home'))
    assert cachefile.default_cache_dir() == tmp_path / 'home' / '.cache' / 'monet_ros'


def test_a_write_is_whole_or_a_warning_and_leaves_no_temporary(tmp_path):
    path = tmp_path / 'a' / 'b.json'
    assert cachefile.write_json(path, {'x': 1}, indent=1) is None
    assert json.loads(path.read_text()) == {'x': 1}
    assert [p.name for p in path.parent.iterdir()] == ['b.json']
    (tmp_path / 'file').write_text('')
    warning = cachefile.write_json(tmp_path / 'file' / 'c.json', {}, what='baseline cache')
    assert warning.startswith(str(tmp_path / 'file' / 'c.json')) and 'not written' in warning
