"""walkassist plot: the figures of walkassist sim --plot from recorded sessions."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from replay_session import SESSION_S, copy_bag, record


@pytest.fixture(scope='module')
def session(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A recorded graph session: the S-shaped scenario, 1.5 s of walk time."""
    return record(tmp_path_factory.mktemp('session') / 'session')


def _is_png(path: Path) -> bool:
    return path.read_bytes()[:8] == b'\x89PNG\r\n\x1a\n' and path.stat().st_size > 5000


def test_session_log_has_the_sim_columns(session: Path) -> None:
    """The bag becomes the log of walkassist sim: every column on the odom time grid, in walk time."""
    from walkassist_ros.session.series import session_log
    from walkassist_ros.sim.walk import LOG_COLUMNS

    s = session_log(session)
    assert set(LOG_COLUMNS) <= set(s.log)
    n = len(s.log['t'])
    assert n >= 35 * SESSION_S and all(len(s.log[c]) == n for c in LOG_COLUMNS)  # odom at 40 Hz
    # the log is on the odom grid (40 Hz): its ends lie within two odom intervals of the session's
    assert s.log['t'][0] == pytest.approx(0.0, abs=0.06) and s.duration == pytest.approx(SESSION_S, abs=0.06)
    assert np.all(np.abs(s.log['F'] - 10.0) <= 1.01)  # the mock's 10 N +- 10 % push
    assert len(s.waypoints) == 3 and s.waypoints[-1][:2] == pytest.approx((6.0, 6.0))
    assert s.pose_source == 'odom'


def test_plot_writes_three_pngs_with_the_replay_beside(session: Path, tmp_path: Path,
                                                       capsys: pytest.CaptureFixture[str]) -> None:
    """``walkassist plot BAG --out DIR --compare REPLAY`` writes path, states and torques PNGs."""
    from walkassist_ros.cli import main
    from walkassist_ros.session.replay import replay

    rep = replay(session, out=tmp_path / 'replayed')
    out = tmp_path / 'fig'
    assert main(['plot', str(session), '--out', str(out), '--compare', str(rep.out), '--quiet']) == 0
    files = [out / 'path.png', out / 'states.png', out / 'torques.png']
    assert all(_is_png(f) for f in files)
    assert 'compared with' in capsys.readouterr().out


def test_plot_integrates_wheel_states_without_odom(session: Path, tmp_path: Path) -> None:
    """Without odom the pose comes from integrating wheel_states, close to the recorded odometry."""
    from walkassist_ros.session.plot import plot_bag
    from walkassist_ros.session.series import session_log

    bag = copy_bag(session, tmp_path / 'no_odom', drop=['/odom'])
    files, log, _ = plot_bag(bag, tmp_path / 'fig')
    assert len(files) == 3 and all(_is_png(f) for f in files)
    assert log.pose_source == 'wheel_states (integrated)'
    ref = session_log(session)
    assert np.interp(1.0, log.log['t'], log.log['y']) == pytest.approx(np.interp(1.0, ref.log['t'], ref.log['y']),
                                                                       abs=1e-3)


def test_plot_without_pose_topics_is_one_clear_error(session: Path, tmp_path: Path,
                                                     capsys: pytest.CaptureFixture[str]) -> None:
    """A bag with neither odom nor wheel_states gives one line naming both."""
    from walkassist_ros.cli import main

    bag = copy_bag(session, tmp_path / 'bare', drop=['/odom', '/wheel_states'])
    assert main(['plot', str(bag), '--out', str(tmp_path / 'fig'), '--quiet']) == 2
    err = capsys.readouterr().err
    assert err.count('\n') == 1 and 'odom' in err and 'wheel_states' in err
