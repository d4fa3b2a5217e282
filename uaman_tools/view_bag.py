"""``uaman view BAG``: a recorded run played to the live view's channels, with its timeline.

The bag is read as ``uaman analyze`` reads it (uaman_bags.read_bag; the
configuration it holds says the model and dt), its samples become the frames
the view node would have sent (``frames_of``: one state per stamp, the first
received; the reference of the same stamp; u = the state's effort on the
actuated joint; the switching term the i-th ``switch_torque`` answering the
i-th state, as uaman_bags.analyze pairs them), decimated on the sample clock,
and a player sends them on the server's clock: the server offers Foxglove's
PlaybackControl over the bag's time range (play, pause, speed, seek from the
app's timeline) and broadcasts the playback time. The last /diagnostics
status of each node goes out when the playback reaches the end.
"""

from __future__ import annotations

import sys
import threading
import time
from typing import Any
from pathlib import Path

import numpy as np

from uaman_config.config import load_config
from uaman_ros.view import Channels, Decimator, Frame, start_server, statuses_json
from uaman_sim.kinematics import link_lengths
from uaman_bags.analyze import config_of
from uaman_bags import BagError, Recording, read_bag

__all__ = ['Player', 'frames_of', 'play']


def frames_of(rec: Recording, *, model: str, scene_rate: float = 50.0,
              plot_rate: float = 100.0) -> list[Frame]:
    """Return the frames of a recording, in stamp order, decimated as the view node decimates.

    BagError when the bag holds no ``state`` message.
    """
    st = rec.streams.get('state')
    if st is None or not len(st):
        raise BagError(f'{rec.path}: the bag holds no state message: nothing to view')
    from uaman_sim.model import MODELS
    actuated = MODELS[model].actuated
    refs: dict[int, tuple[float, ...]] = {}
    ref = rec.streams.get('reference')
    if ref is not None and ref.stamp_ns is not None and ref.values is not None:
        for s, row in zip(ref.stamp_ns.tolist(), ref.values[:, :4].tolist()):
            refs.setdefault(int(s), tuple(row))
    sw = rec.streams.get('switch_torque')
    switch = sw.values.tolist() if sw is not None and sw.values is not None else []
    scene, plot = Decimator(scene_rate), Decimator(plot_rate)
    seen: set[int] = set()
    out = []
    assert st.stamp_ns is not None and st.values is not None  # a state stream has both
    for i, (s, row) in enumerate(zip(st.stamp_ns.tolist(), st.values.tolist())):
        s = int(s)
        if s in seen:
            continue
        seen.add(s)
        on_scene, on_plot = scene.due(s), plot.due(s)
        if not (on_scene or on_plot):
            continue
        out.append(Frame(t_ns=s, x=tuple(row[:4]), r=refs.get(s), u=float(row[4 + actuated]),
                         switching=float(switch[i]) if i < len(switch) else None,
                         scene=on_scene, plot=on_plot))
    return out


class Player:
    """Sends frames on the playback clock; the server's PlaybackControl moves that clock.

    ``log(frame)`` logs one frame; ``broadcast(t_ns)`` says the playback time; ``on_end(t_ns)``
    is called when the playback reaches the end.
    ``speed``: playback speed (1 real time); ``loop``: start again at the end.
    """

    def __init__(self, frames: list[Frame], *, log, broadcast, speed: float = 1.0, loop: bool = False,
                 on_end=None) -> None:
        if not frames:
            raise ValueError('nothing to play: no frames')
        if not speed > 0.0:
            raise ValueError(f'--speed must be > 0, got {speed}')
        self.frames = frames
        self.stamps = np.array([f.t_ns for f in frames], dtype=np.int64)
        self.start, self.end = int(self.stamps[0]), int(self.stamps[-1])
        self._log, self._broadcast, self._on_end = log, broadcast, on_end
        self.speed = float(speed)
        self.loop = loop
        self.playing = True
        self.now = self.start
        self.next = 0  # index of the next frame to send
        self.ended = False
        self.sent = 0
        self.seeks = 0
        self._lock = threading.Lock()

    def seek(self, t_ns: int) -> None:
        """Move the playback time to ``t_ns`` (clamped to the bag's range)."""
        with self._lock:
            self.now = int(min(max(t_ns, self.start), self.end))
            self.next = int(np.searchsorted(self.stamps, self.now, side='left'))
            self.ended = False
            self.seeks += 1

    def advance(self, wall_s: float) -> None:
        """Move the playback time on by ``wall_s`` wall seconds and send the frames up to it."""
        with self._lock:
            if self.playing and not self.ended:
                self.now = min(self.now + int(wall_s * self.speed * 1e9), self.end)
            while self.next < len(self.frames) and self.stamps[self.next] <= self.now:
                self._log(self.frames[self.next])
                self.next += 1
                self.sent += 1
            self._broadcast(self.now)
            if self.now >= self.end and self.next >= len(self.frames):
                if self._on_end is not None:
                    self._on_end(self.end)
                if self.loop:
                    self.now, self.next = self.start, 0
                else:
                    self.ended = True

    def request(self, req):
        """Apply a PlaybackControlRequest from a client; the PlaybackState to answer."""
        from foxglove.websocket import PlaybackCommand, PlaybackState, PlaybackStatus
        did_seek = req.seek_time is not None
        if did_seek:
            self.seek(int(req.seek_time))
        with self._lock:
            self.playing = req.playback_command == PlaybackCommand.Play
            if req.playback_speed and req.playback_speed > 0:
                self.speed = float(req.playback_speed)
            if self.playing and self.ended:
                self.now, self.next, self.ended = self.start, 0, False
            status = (PlaybackStatus.Ended if self.ended else
                      PlaybackStatus.Playing if self.playing else PlaybackStatus.Paused)
            return PlaybackState(status=status, current_time=self.now, playback_speed=self.speed,
                                 did_seek=did_seek, request_id=req.request_id)


def _listener(player: Player):
    from foxglove.websocket import ServerListener

    class Listener(ServerListener):
        def on_playback_control_request(self, request):
            return player.request(request)
    return Listener()


def play(path: str | Path, *, host: str = '127.0.0.1', port: int = 8765, speed: float = 1.0,
         loop: bool = False, config: str | None = None, once: bool = False,
         scene_rate: float = 50.0, plot_rate: float = 100.0, period: float = 0.01) -> int:
    """Serve a bag on the view's channels until Ctrl-C (``once``: until played to the end); exit code."""
    import foxglove
    rec = read_bag(path)
    cfg = config_of(rec, fallback=load_config(config) if config else None)
    model = cfg.plant['model']
    frames = frames_of(rec, model=model, scene_rate=scene_rate, plot_rate=plot_rate)
    ctx = foxglove.Context()
    channels = Channels(ctx, model=model, lengths=link_lengths(model))
    statuses = statuses_json([{'name': n, **v} for n, v in rec.diagnostics.items()])
    server: Any = None  # (started below; the player broadcasts through it once it runs)
    player = Player(frames, log=channels.log_frame, broadcast=lambda t: server.broadcast_time(t),
                    speed=speed, loop=loop, on_end=lambda t: channels.log_diagnostics(t, statuses))
    server = start_server(host=host, port=port, listener=_listener(player), parameters=False, time=True,
                          context=ctx, playback_range=(player.start, player.end))
    print(f'uaman view: {path}, {len(frames)} frames over {(player.end - player.start) / 1e9:.3f} s '
          f'at speed {speed:g}, on ws://{host}:{server.port}; Ctrl-C ends it', file=sys.stderr)
    last = time.monotonic()
    try:
        while not (once and player.ended):
            time.sleep(period)
            now = time.monotonic()
            player.advance(now - last)
            last = now
        time.sleep(0.5)  # the last messages leave the server's queues
    except KeyboardInterrupt:
        pass
    finally:
        server.stop()
    print(f'uaman view: sent {player.sent} frames', file=sys.stderr)
    return 0
