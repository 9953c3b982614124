"""Chart data reaches viser as the setter would send it (charts.set_data), on a real server."""

from __future__ import annotations

import numpy as np
import pytest
import viser

from tests.conftest import free_port
from vdamp_dash.dashboard import charts


@pytest.fixture
def server():
    s = viser.ViserServer(host="127.0.0.1", port=free_port(), verbose=False)
    yield s
    s.stop()


def _queued(server: viser.ViserServer, handle, assign) -> list:
    """The GUI update messages queued for the page while ``assign`` runs (viser's own queue,
    called through)."""
    ws = handle._impl.gui_api._websock_interface
    seen = []
    queue = ws.queue_message

    def spy(message):
        seen.append(message)
        return queue(message)

    ws.queue_message = spy
    try:
        assign()
    finally:
        ws.queue_message = queue
    return [m for m in seen if type(m).__name__ == "GuiUpdateMessage"]


def test_set_data_stores_and_queues_what_the_setter_does(server):
    spec = ({"label": "t"}, {"label": "a"}, {"label": "b"})
    by_setter = server.gui.add_uplot(data=(np.zeros(2),) * 3, series=spec)
    by_helper = server.gui.add_uplot(data=(np.zeros(2),) * 3, series=spec)
    t = np.linspace(0.0, 1.0, 50)
    arrays = (t, np.sin(t), np.arange(50, dtype=np.int64))  # an int array is cast to float64
    m1 = _queued(server, by_setter, lambda: setattr(by_setter, "data", arrays))
    m2 = _queued(server, by_helper, lambda: charts.set_data(by_helper, arrays))
    assert len(m1) == len(m2) == 1
    sent1, sent2 = m1[0].updates["data"], m2[0].updates["data"]
    for a, b, stored in zip(sent1, sent2, by_helper._impl.props.data, strict=True):
        assert b.dtype == np.float64 and stored.dtype == np.float64
        np.testing.assert_array_equal(a, b)
        np.testing.assert_array_equal(stored, b)
    t[:] = -1.0  # the caller reuses its buffer: neither the stored nor the queued data change
    assert sent2[0][0] == 0.0 and by_helper._impl.props.data[0][0] == 0.0


def test_set_data_on_a_removed_chart_fails_as_the_setter_does(server):
    handle = server.gui.add_uplot(data=(np.zeros(2),) * 2, series=({"label": "t"}, {"label": "a"}))
    handle.remove()
    with pytest.raises(RuntimeError, match="removed"):
        charts.set_data(handle, (np.zeros(3), np.ones(3)))
