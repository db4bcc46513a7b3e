"""``matchanything serve`` on a port that is taken says which option fixes it."""

import socket

import pytest

from app.cli import main
from app.server import launch


@pytest.fixture
def busy_port():
    with socket.socket() as listener:
        listener.bind(("127.0.0.1", 0))
        listener.listen()
        yield listener.getsockname()[1]


def test_a_busy_port_is_named_with_the_option_to_pick_another(busy_port, tmp_path, capsys):
    with pytest.raises(OSError, match=f"port {busy_port} is in use; pick another with --port"):
        launch(port=busy_port, block=False, database=tmp_path / "gt.sqlite")
    assert main(["serve", "--port", str(busy_port), "--db", str(tmp_path / "gt.sqlite")]) == 2
    error = capsys.readouterr().err
    assert f"port {busy_port} is in use; pick another with --port" in error
    assert "GRADIO_SERVER_PORT" not in error
