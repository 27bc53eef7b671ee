"""The live view: a WebSocket client (``foxglove.websocket.v1``) sees the channels advertised and
receives messages while the recording goes on; the file path does not wait for the viewer.
"""

from __future__ import annotations

import json
import threading
from pathlib import Path

import pytest
from record_helpers import running_emulator

from omotion.mcap import read_session
from omotion.record.recorder import Recorder, RecordOptions

websockets = pytest.importorskip("websockets.sync.client", reason="the websockets package is not installed")
pytest.importorskip("foxglove", reason="the foxglove-sdk package is not installed")


def test_foxglove_server_advertises_and_delivers(tmp_path: Path) -> None:
    from omotion.record.live import LiveView

    view = LiveView("127.0.0.1", 0, filter_name="madgwick")
    try:
        with websockets.connect(
            f"ws://127.0.0.1:{view.port}",
            subprotocols=["foxglove.websocket.v1", "foxglove.sdk.v1"],
            open_timeout=10,
        ) as ws:
            assert ws.subprotocol in ("foxglove.websocket.v1", "foxglove.sdk.v1")
            channels: dict[str, int] = {}
            for _ in range(20):
                msg = json.loads(ws.recv(timeout=10))
                if msg.get("op") == "advertise":
                    channels.update({c["topic"]: c["id"] for c in msg["channels"]})
                if len(channels) >= 3:
                    break
            assert {"/imu/data_raw", "/imu/mag", "/orientation/madgwick"} <= set(channels)
            ws.send(
                json.dumps(
                    {
                        "op": "subscribe",
                        "subscriptions": [
                            {"id": i, "channelId": channels[t]} for i, t in enumerate(sorted(channels))
                        ],
                    }
                )
            )
            with running_emulator("tcp", speed=1.0, duration_s=30.0) as (emu, addr):
                result = {}
                rec = Recorder(
                    addr,
                    RecordOptions(
                        out_dir=tmp_path / "out", duration_s=5.0, session="live", reconnect_timeout_s=2.0
                    ),
                    on_block=view.submit,
                )
                th = threading.Thread(target=lambda: result.update(s=rec.run()), daemon=True)
                th.start()
                got: dict[int, list[dict]] = {}
                sub_of = {i: t for i, t in enumerate(sorted(channels))}
                ori_id = sorted(channels).index("/orientation/madgwick")
                # raw topics flow at once; orientation once the filter is compiled (numba caches it)
                while len(got.get(ori_id, [])) < 5 or sum(len(v) for v in got.values()) < 60:
                    data = ws.recv(timeout=120)
                    if (
                        isinstance(data, bytes) and data[0] == 0x01
                    ):  # message data: op, sub id, log time, payload
                        sub = int.from_bytes(data[1:5], "little")
                        got.setdefault(sub, []).append(json.loads(data[13:]))
                th.join(60)
                emu.stop_event.set()
            assert not th.is_alive()
        topics = {sub_of[k] for k in got}
        assert {"/imu/data_raw", "/orientation/madgwick"} <= topics
        ori = next(m for k, v in got.items() if sub_of[k] == "/orientation/madgwick" for m in v)
        q = ori["orientation"]
        assert abs(q["x"] ** 2 + q["y"] ** 2 + q["z"] ** 2 + q["w"] ** 2 - 1) < 1e-6
        imu = next(m for k, v in got.items() if sub_of[k] == "/imu/data_raw" for m in v)
        assert 5 < (sum(imu["linear_acceleration"][a] ** 2 for a in "xyz")) ** 0.5 < 15  # gravity, m/s²
    finally:
        view.close()
    # the file got every sample whatever the viewer did
    assert len(read_session(result["s"].segments[0].mcap)) == 500


def test_live_option_parsing() -> None:
    from omotion.errors import ConfigError
    from omotion.record.live import parse_live

    assert parse_live("8765") == ("127.0.0.1", 8765)
    assert parse_live("0.0.0.0:9000") == ("0.0.0.0", 9000)
    with pytest.raises(ConfigError, match="invalid --live"):
        parse_live("host:port")
