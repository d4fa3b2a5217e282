"""StreamPin on a stand-in graph: who may speak, and when a refusal is only the owner having left."""

from uaman_ros.messages import ReferenceWindow, StreamPin


class _Info:
    def __init__(self, gid: bytes, name: str) -> None:
        self.endpoint_gid, self.node_name = gid, name


class _Log:
    def __getattr__(self, level):
        return lambda *a, **k: None


class _Graph:
    """The publishers of one topic (GID -> node name), as rclpy's graph calls report them."""

    def __init__(self) -> None:
        self.endpoints: dict[bytes, str] = {}

    def get_publishers_info_by_topic(self, topic):
        return [_Info(g, n) for g, n in self.endpoints.items()]

    def get_logger(self):
        return _Log()

    # the subscription's side
    topic_name = '/torque'

    def get_publisher_count(self) -> int:
        return len(self.endpoints)


def _pin(graph: _Graph) -> StreamPin:
    return StreamPin(graph, graph, owner='controller', quarantine=0.5, period=0.2)


def test_the_owner_left_and_nobody_else_is_there():
    """The owner left and nobody else is there."""
    g = _Graph()
    pin = _pin(g)
    assert not pin.admit(0.0) and not pin.owner_left(0.0)  # nothing pinned yet: not the owner's
    g.endpoints[b'A'] = 'controller'
    assert pin.admit(0.1) and pin.pinned == {b'A'}
    del g.endpoints[b'A']
    assert not pin.admit(0.2)          # its queued last messages are not taken by the controller
    assert pin.owner_left(0.2)         # but they are the owner's: no stray was there


def test_a_stray_is_never_the_owner_having_left():
    """A stray is never the owner having left."""
    g = _Graph()
    pin = _pin(g)
    g.endpoints[b'A'] = 'controller'
    assert pin.admit(0.0)
    g.endpoints[b'S'] = 'stray'
    assert not pin.admit(0.1) and not pin.owner_left(0.1)
    del g.endpoints[b'A']
    assert not pin.admit(0.2) and not pin.owner_left(0.2)   # the stray is still there
    del g.endpoints[b'S']
    assert not pin.admit(0.3) and not pin.owner_left(0.3)   # its quarantine: its messages may be queued
    assert not pin.owner_left(0.65)  # until 0.5 s after the stray was last seen (0.2 s)
    assert pin.owner_left(0.75)


def test_a_stray_named_as_the_owner_while_the_owner_is_there_is_refused():
    """A stray named as the owner while the owner is there is refused."""
    g = _Graph()
    pin = _pin(g)
    g.endpoints[b'A'] = 'controller'
    assert pin.admit(0.0)
    g.endpoints[b'B'] = 'controller'
    assert not pin.admit(0.1) and not pin.owner_left(0.1) and pin.pinned == {b'A'}


def test_a_reference_window_keeps_the_newest_samples_up_to_its_limit_and_drops_those_before_a_state():
    """A reference window keeps the newest samples up to its limit and drops those before a state."""
    refs = ReferenceWindow(limit=3)
    for k in range(5):
        refs.keep(k * 1_000_000, [float(k)])
    assert list(refs) == [2_000_000, 3_000_000, 4_000_000]
    refs.drop_before(3_000_000)
    assert refs.get(3_000_000) == [3.0] and 2_000_000 not in refs and len(refs) == 2
    refs.drop_before(9_000_000)
    assert not refs
