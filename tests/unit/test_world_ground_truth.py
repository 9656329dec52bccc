"""The simulator's ground truth read from MuJoCo's constraint arrays agrees with MuJoCo's per-contact API.

`grip_record` takes the tangential rows of `efc_vel` (their sign from which geom is the object) and the contacts
take `efc_force`; here they are checked, all through a grasp, against velocities from `mj_objectVelocity` at each
contact point and forces from `mj_contactForce`.
"""

from __future__ import annotations

import mujoco
import numpy as np

from sim_backends.world import SimWorld


def _kinematic_velocity(world: SimWorld, i: int, body: int) -> np.ndarray:
    """The object's velocity over `body` at contact i (world), from both bodies' spatial velocities, tangential part."""
    model, data = world.model, world.data
    point = data.contact.pos[i]
    normal = data.contact.frame[i, :3]
    velocity = []
    for b in (world.object_body, body):
        v = np.zeros(6)
        mujoco.mj_objectVelocity(model, data, mujoco.mjtObj.mjOBJ_XBODY, b, v, 0)
        velocity.append(v[3:] + np.cross(v[:3], point - data.xpos[b]))
    relative = velocity[0] - velocity[1]
    return relative - normal * (relative @ normal)


def _check(world: SimWorld, seen: dict) -> None:
    model, data = world.model, world.data
    links = sorted({model.body(model.geom_bodyid[g]).name for g in world.pad_geoms})
    record = world.grip_record(links)
    speeds, velocities = record["sliding"], record["sliding_velocity"]
    expected = dict.fromkeys(links, 0.0)
    vectors: dict[str, list[np.ndarray]] = {name: [] for name in links}
    contacts = world.hand_object_contacts()
    listed = 0
    force6 = np.zeros(6)
    for i in range(data.ncon):
        g1, g2 = data.contact.geom[i]
        object_first = g1 in world.object_geoms
        if object_first == (g2 in world.object_geoms):
            continue
        hand_geom = g2 if object_first else g1
        body = int(model.geom_bodyid[hand_geom])
        name = model.body(body).name
        if name in expected:
            vector = _kinematic_velocity(world, i, body)
            expected[name] = max(expected[name], float(np.linalg.norm(vector)))
            vectors[name].append(data.xmat[body].reshape(3, 3).T @ vector)  # in the body's frame
            seen["speeds"] += 1
        if body in world.hand_bodies:
            mujoco.mj_contactForce(model, data, i, force6)
            frame = data.contact.frame[i].reshape(3, 3)
            force = frame.T @ force6[:3] * (-1.0 if object_first else 1.0)
            np.testing.assert_array_equal(contacts[listed].force_world, force)
            np.testing.assert_array_equal(contacts[listed].position, data.contact.pos[i])
            assert contacts[listed].geom_id == hand_geom
            listed += 1
            seen["forces"] += 1
    assert listed == len(contacts)
    for name in links:
        assert abs(speeds[name] - expected[name]) <= 1e-12 + 1e-9 * expected[name], name
        mean = np.mean(vectors[name], axis=0) if vectors[name] else np.zeros(3)
        np.testing.assert_allclose(velocities[name], mean, rtol=1e-9, atol=1e-12, err_msg=name)
    seen["moving"] += sum(v > 1e-4 for v in expected.values())


def test_sliding_velocities_and_contact_forces_agree_with_mujocos_api() -> None:
    from tools.apps.dryrun import DryRunConfig, prepare_scene, run_grasp
    from tools.logs.mcap_log import MemoryRecorder

    # A heavy, slippery sphere on the LEAP: contacts that slide during the lift.
    cfg = DryRunConfig(object="sphere", object_mass=0.4, object_friction=0.3, tactile="ideal", log_mode="memory")
    scene = prepare_scene(cfg)
    seen = {"speeds": 0, "forces": 0, "moving": 0}
    original_step = scene.world.step

    def checked_step(n: int = 1) -> None:
        original_step(n)
        if round(scene.world.time / scene.world.timestep) % 10 == 0:
            _check(scene.world, seen)

    scene.world.step = checked_step  # type: ignore[method-assign]
    run_grasp(cfg, scene, MemoryRecorder())
    assert seen["speeds"] > 100 and seen["forces"] > 100 and seen["moving"] > 10, seen
