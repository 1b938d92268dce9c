"""The composed process's handoff (coord_nn_control.handoff): the instant it hands the
controller holds the numbers the controller reads from the published messages, and the
session decides on it as on the messages."""
import numpy as np

from coord_nn_control.handoff import StateHandoff, planar_pose
from coord_nn_control.node_logic import MeasurementPairing
from coord_sim.backend import open_backend
from coord_sim.hold import hold_torque
from coord_sim.params import sim_params
from coord_sim.scenario import scenario_params
from msg_config import topics as T
from msg_config.node_params import SIMULATOR_NODE_PARAMS
from msg_config.schema import ParamSet
from msg_config.step_messages import DECODERS, StateMessages

from test_node_session import MS, controller, instant, offer, session  # noqa: F401

NAMES = T.joint_names(2, 3)


def stepped_backend():
    """The planar simulator's backend after one step under its hold plus 0.5 N m."""
    b = open_backend(sim_params(), scenario_params(), ParamSet(SIMULATOR_NODE_PARAMS, {}), "/")
    b.advance(hold_torque(b.chain, b.state, 0.0) + 0.5, 0)
    return b


def read_back(b, stamp):
    """What the controller node reads from the messages the simulator publishes."""
    out, (position, orientation) = StateMessages(NAMES, T.WORLD_FRAME), b.pose()
    joints = DECODERS[T.JOINT_STATE_TYPE](out.joint_state(stamp, b.q, b.dq, np.zeros((2, 3))))
    wrench = [DECODERS[T.WRENCH_TYPE](out.wrench6(stamp, F)) for F in b.wrench()]
    return {"joints": T.joint_state_arrays(joints, NAMES, finite=False,
                                           fields=("position", "velocity")),
            **{i: T.wrench_array(w, finite=False) for i, w in enumerate(wrench)},
            "pose": T.pose_array(DECODERS[T.POSE_TYPE](
                out.pose_quaternion(stamp, position, orientation)), finite=False),
            "twist": T.twist_array(DECODERS[T.TWIST_TYPE](out.twist6(stamp, b.twist())),
                                   finite=False)}


def test_the_planar_instant_is_what_the_messages_carry():
    b, handed = stepped_backend(), []
    StateHandoff(2, 3, False, lambda stamp, entry: handed.append((stamp, entry)))(
        7 * MS, b.q, b.dq, *b.pose(), b.twist(), b.wrench())
    (stamp, entry), = handed
    expected = read_back(b, 7 * MS)
    assert stamp == 7 * MS and entry.keys() == expected.keys()
    for key in ("pose", "twist", 0, 1):
        assert np.array_equal(entry[key], expected[key]), key
    for got, want in zip(entry["joints"], expected["joints"]):
        assert got.shape == (2, 3) and np.array_equal(got, want)
    assert abs(entry["twist"][2]) > 0 and abs(entry[0][2]) > 0     # the in-plane rz moved


def test_the_spatial_instant_has_the_joints_and_the_six_d_wrenches():
    handed, F = [], np.arange(12.0).reshape(2, 6)
    q = np.linspace(-1.0, 1.0, 12)
    StateHandoff(2, 6, True, lambda stamp, entry: handed.append(entry))(
        1, q, -q, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0), np.zeros(6), F)
    entry, = handed
    assert entry.keys() == {"joints", 0, 1}
    assert np.array_equal(entry["joints"][0], q.reshape(2, 6))
    assert np.array_equal(entry[1], F[1])


def test_planar_pose_reads_minus_q_as_q():
    theta = 3.0
    q = (0.0, 0.0, np.sin(theta / 2), np.cos(theta / 2))
    minus = tuple(-v for v in q)
    assert np.allclose(planar_pose((1.0, 2.0, 0.0), q), [1.0, 2.0, theta], atol=1e-15)
    assert np.array_equal(planar_pose((1.0, 2.0, 0.0), minus), planar_pose((1.0, 2.0, 0.0), q))


def test_an_instant_handed_over_is_answered_as_its_messages_are(controller):
    ses, g = session(controller)
    offer(ses, controller, 5 * MS, 0)
    by_messages = g.outputs[0][0].tau
    ses, g = session(controller)
    ses.offer_instant(5 * MS, instant(controller), 0, False, 0, lambda: True)
    assert np.array_equal(g.outputs[0][0].tau, by_messages) and ses.counts.steps == 1
    ses.offer_instant(5 * MS, instant(controller), 0, False, 1 * MS, lambda: True)
    assert ses.counts.steps == 1 and ses.pairing.dropped == {"out_of_order": 1}
    assert ses.pairing.last_drop == "out_of_order: joints stamped 5000000 ns, already at " \
                                    "5000000 ns"


def test_the_instant_checks_are_those_of_the_messages():
    p = MeasurementPairing(lambda: {"joints"}, lambda key: f"topic {key}", 0.5e9, 0.05e9)
    assert p.offer_instant(10**9, {}, 10**8) is None                 # 0.9 s ahead
    assert p.offer_instant(10**8, {}, 2 * 10**8, check_age=True) is None     # 0.1 s old
    assert p.offer_instant(10**8, {"joints": 1}, 2 * 10**8) == (10**8, {"joints": 1})
    assert p.dropped == {"future": 1, "stale": 1}
    assert p.last_drop == "stale: topic joints is 0.1000 s old"
