"""The bridge between ROS 2 (through rmw_zenoh's keys) and the grasp service.

In: for each camera, a depth ``sensor_msgs/msg/Image`` and its ``sensor_msgs/msg/CameraInfo``, paired by
header stamp (within ``stamp_tolerance_s``), become a range view published into one scene with
:class:`client.ViewPublisher`: the newest image that pairs, at most one per ``view_interval_s`` (older
ones are superseded; a camera streams far faster than plans are made). ``world_M_sensor`` is a static
transform given by the user, or the chain of ``/tf_static`` transforms from the world frame to the
image's ``header.frame_id``.

Out: when every camera has published a view since the last plan (a new view set), or ``plan_period_s``
after the first new view when some camera is silent, the bridge waits until the service holds those
views (``scene_status``), asks for a plan (``GraspClient.plan``) and publishes its grasps, best first, as
``geometry_msgs/msg/PoseArray`` and ``visualization_msgs/msg/MarkerArray`` (a DELETEALL marker, then one
LINE_LIST of gripper boxes per grasp), in the bridge's world frame (the frame its views were placed in;
a service whose plans carry another ``frame_id`` gets a warning) with the plan's stamp (protocol 1.2;
before it the time of the reply). A "not graspable" answer publishes an empty PoseArray and
only the DELETEALL marker, so that no stale grasp stays on screen.

Refusals (an encoding that is not depth, distortion, no camera info within the tolerance, no transform)
are logged once per topic and reason, kept in :attr:`Bridge.errors`, and the bridge keeps running.
All work happens in the thread that calls :meth:`Bridge.step` (zenoh callbacks only queue samples).
"""

from __future__ import annotations

import logging
import threading
import time
from collections import deque
from dataclasses import dataclass, field

import numpy as np
import zenoh

from client import GraspClient, ViewPublisher, keys
from client.errors import GraspSearchError, NotGraspableError, UnknownSceneError

from . import messages as rm
from .rmw import Qos, RawSample, Ros2Node, Ros2Publisher, Ros2Subscription

__all__ = ["Bridge", "BridgeParams", "CameraSpec", "PublishedPlan"]

IMAGE = "sensor_msgs/msg/Image"
INFO = "sensor_msgs/msg/CameraInfo"
TF = "tf2_msgs/msg/TFMessage"
POSES = "geometry_msgs/msg/PoseArray"
MARKERS = "visualization_msgs/msg/MarkerArray"


@dataclass(frozen=True)
class CameraSpec:
    """One ROS 2 depth camera."""

    image_topic: str  #: e.g. "/camera/depth/image_rect_raw"
    info_topic: str  #: e.g. "/camera/depth/camera_info"
    sensor: str  #: the sensor name its views get in the scene


@dataclass(frozen=True)
class BridgeParams:
    """How the bridge listens, pairs, plans and publishes."""

    scene: str  #: scene the views go to and plans are asked for
    cameras: tuple[CameraSpec, ...]  #: at least one
    world_frame: str = "world"  #: the frame poses are in (and /tf_static chains start from)
    #: (4, 4) world_M_sensor rows for every camera (a single camera, or cameras that share a frame); None:
    #: from /tf_static
    world_M_sensor: tuple[tuple[float, ...], ...] | None = None
    stamp_tolerance_s: float = 0.005  #: image and camera info pair when their stamps differ by at most this
    pending_s: float = 2.0  #: an image with no camera info or transform is dropped after this long
    #: a camera publishes at most one view per this many seconds (the newest image that pairs; cameras
    #: stream at 30 Hz, a plan takes about half a second)
    view_interval_s: float = 0.5
    grasps_topic: str = "/graspsearch/grasps"
    markers_topic: str = "/graspsearch/grasp_markers"
    k: int = 3  #: grasps asked for
    deadline_s: float = 20.0  #: per plan
    plan_period_s: float = 2.0  #: plan this long after the first new view even if some camera is silent
    noise: tuple[float, float] = (0.0005, 0.0012)  #: the cameras' depth noise sigma0 (m), k (1/m)
    domain: int = 0  #: ROS_DOMAIN_ID
    distro: str = "jazzy"
    node: str = "graspsearch_bridge"
    namespace: str = "/"
    image_qos: Qos = field(default_factory=lambda: Qos(reliability="best_effort"))
    #: give views the time of reception instead of the image stamp (cameras on simulated time, or clocks
    #: that disagree with the service's: it refuses views older than its view_max_age_s)
    restamp: bool = False
    #: publish the grasps transient local (the last plan kept for late joiners, as a latched topic: rviz
    #: started later still shows them); needs zenoh timestamping on the session
    latch: bool = True

    def __post_init__(self) -> None:
        if not self.cameras:
            raise ValueError("bridge.cameras: at least one camera (image and camera_info topics) is needed")
        keys.check_name("scene", self.scene)
        for c in self.cameras:
            keys.check_name("sensor", c.sensor)
        images = [c.image_topic for c in self.cameras]
        if len(set(images)) != len(images):
            raise ValueError(f"bridge.cameras: each camera needs its own image topic, got {images}")
        sensors = [c.sensor for c in self.cameras]
        if len(set(sensors)) != len(sensors):
            raise ValueError(f"bridge.cameras: sensor names must differ, got {sensors}")
        if self.world_M_sensor is not None:
            m = np.asarray(self.world_M_sensor, dtype=np.float64)
            if m.shape != (4, 4) or not np.isfinite(m).all():
                raise ValueError("bridge.world_M_sensor must be 4 rows of 4 finite numbers")
        for name in ("stamp_tolerance_s", "pending_s", "view_interval_s", "deadline_s", "plan_period_s"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and np.isfinite(v) and v >= 0):
                raise ValueError(f"bridge.{name} must be a finite number >= 0 seconds, got {v!r}")
        if isinstance(self.k, bool) or not isinstance(self.k, int) or self.k < 1:
            raise ValueError(f"bridge.k must be an integer >= 1, got {self.k!r}")


@dataclass(frozen=True)
class PublishedPlan:
    """What the bridge published for one plan."""

    reply: object  #: the PlanReply, or None when not graspable
    frame_id: str
    stamp: float  #: seconds since the epoch, as put in the headers
    views: tuple[tuple[str, int], ...]  #: (sensor, seq) of the views the plan was asked for
    reason: str = ""  #: why there are no grasps ("" when there are)


class _Camera:
    def __init__(self, spec: CameraSpec, image: Ros2Subscription, info: Ros2Subscription) -> None:
        self.spec, self.image, self.info = spec, image, info
        self.infos: deque = deque(maxlen=16)  # decoded CameraInfo messages, newest last
        self.pending: deque[tuple[object, float]] = deque(maxlen=8)  # (Image, received monotonic)
        self.fresh_seq: int | None = None  # seq of the newest view published since the last plan
        self.last_view: float | None = None  # time.monotonic() of the last view published


class Bridge:
    """ROS 2 depth cameras in, grasps out; see the module docstring.

    Parameters
    ----------
    session : an open zenoh session reaching the ROS 2 graph and the grasp service (not closed here)
    params : :class:`BridgeParams`
    gripper : the :class:`graspsearch.gripper.Gripper` the markers draw when a reply does not say which hand
        the service planned for (protocol 1.2 replies do)
    prefix : the cell's key prefix
    log : a logger
    """

    def __init__(
        self,
        session: zenoh.Session,
        params: BridgeParams,
        gripper,
        *,
        prefix: str,
        log: logging.Logger | None = None,
    ) -> None:
        self.params = params
        self.gripper = gripper
        self.log = log or logging.getLogger("graspsearch.bridge")
        self.node = Ros2Node(
            session, params.node, namespace=params.namespace, domain=params.domain, distro=params.distro
        )
        self.typestore = self.node.typestore
        self._wake = threading.Event()  # set by every subscription when a sample arrives
        try:
            self.cameras = [
                _Camera(
                    c,
                    self.node.subscription(c.image_topic, IMAGE, params.image_qos, wake=self._wake),
                    self.node.subscription(c.info_topic, INFO, params.image_qos, maxlen=16, wake=self._wake),
                )
                for c in params.cameras
            ]
            self.tf = rm.TfBuffer()
            self.tf_sub = (
                self.node.subscription(
                    "/tf_static",
                    TF,
                    Qos(durability="transient_local", depth=100),
                    maxlen=256,
                    wake=self._wake,
                )
                if params.world_M_sensor is None
                else None
            )
            out_qos = Qos(durability="transient_local", depth=1) if params.latch else Qos()
            self.grasp_pub: Ros2Publisher = self.node.publisher(params.grasps_topic, POSES, out_qos)
            self.marker_pub: Ros2Publisher = self.node.publisher(params.markers_topic, MARKERS, out_qos)
            # the loop serves every camera and the plans: a view never waits for a subscriber here (a
            # service that comes up later gets the next views; ViewPublisher.unmatched says which went out
            # with none, and _note_match logs it)
            self.views = ViewPublisher(params.scene, session=session, prefix=prefix, match_timeout_s=0.0)
            self.client = GraspClient(session=session, prefix=prefix)
        except BaseException:
            self.node.close()
            raise
        self.errors: deque[str] = deque(maxlen=100)
        self.published: deque[PublishedPlan] = deque(maxlen=20)
        self.views_published = 0
        self._said: set[str] = set()
        self._first_fresh: float | None = None

    # -- refusals -----------------------------------------------------------------------------------
    def _refuse(self, topic: str, message: str, kind: str | None = None) -> None:
        """Keep a refusal in :attr:`errors` and log it once per topic and ``kind`` (the message itself when
        None): cameras publish at 30 Hz, and a message that names a stamp differs every time."""
        text = f"{topic}: {message}"
        self.errors.append(text)
        said = f"{topic}: {kind or message}"
        if said not in self._said and len(self._said) < 1000:
            self._said.add(said)
            self.log.warning("refused: %s", text, extra={"topic": topic, "reason": message})

    def _decode(self, sub: Ros2Subscription, raw: RawSample):
        if raw.type_hash not in (self.node.type_hash(sub.msgtype), "TypeHashNotSupported"):
            key = f"hash:{sub.topic}:{raw.type_hash}"
            if key not in self._said:
                self._said.add(key)
                self.log.info(
                    "%s: type hash %s differs from %s's; decoding anyway",
                    sub.topic,
                    raw.type_hash,
                    self.node.distro.name,
                    extra={"topic": sub.topic, "theirs": raw.type_hash},
                )
        try:
            return sub.decode(raw)
        except ValueError as e:
            self._refuse(sub.topic, str(e))
            return None

    # -- one turn ----------------------------------------------------------------------------------
    def step(self, timeout_s: float = 0.05) -> None:
        """Take what arrived, publish the views that pair up, plan when a view set is complete."""
        self._wake.clear()  # a sample arriving from here on ends the wait below
        if self.tf_sub is not None:
            for raw in self.tf_sub.take():
                msg = self._decode(self.tf_sub, raw)
                if msg is not None:
                    self.tf.add(msg)
        got_any = False
        for cam in self.cameras:
            for raw in cam.info.take():
                msg = self._decode(cam.info, raw)
                if msg is not None:
                    cam.infos.append(msg)
            for raw in cam.image.take():
                msg = self._decode(cam.image, raw)
                if msg is not None:
                    cam.pending.append((msg, raw.received))
                    got_any = True
            self._pair(cam)
        self._maybe_plan()
        if not got_any:
            self._wake.wait(timeout_s)

    def _pair(self, cam: _Camera) -> None:
        """Publish the newest image of ``cam`` that pairs with a camera info and has a transform; older
        images are superseded by it; at most one view per ``view_interval_s``."""
        now = time.monotonic()
        newest_first = list(cam.pending)[::-1]
        cam.pending.clear()
        if cam.last_view is not None and now - cam.last_view < self.params.view_interval_s:
            cam.pending.extend(newest_first[:1])  # wait with the newest only
            return
        keep: list = []
        tol = self.params.stamp_tolerance_s
        for img, received in newest_first:
            t_img = rm.stamp_seconds(img.header.stamp)
            info = min(
                (i for i in cam.infos if abs(rm.stamp_seconds(i.header.stamp) - t_img) <= tol),
                key=lambda i: abs(rm.stamp_seconds(i.header.stamp) - t_img),
                default=None,
            )
            if info is None:
                why = (
                    f"no camera_info on {cam.spec.info_topic} within {tol * 1e3:.1f} ms of the image "
                    f"stamp {t_img:.6f}"
                )
                self._hold(cam, keep, img, received, now, why, "no camera_info")
                continue
            try:
                depth = rm.depth_from_image(img)
                fx, fy, cx, cy = rm.camera_intrinsics(info, img.width, img.height)
            except ValueError as e:
                self._refuse(cam.spec.image_topic, str(e))
                continue
            world_M_sensor = self._world_M_sensor(img.header.frame_id)
            if world_M_sensor is None:
                why = (
                    f"no transform from {self.params.world_frame!r} to {img.header.frame_id!r} in /tf_static"
                )
                self._hold(cam, keep, img, received, now, why, "no transform")
                continue
            unheard = cam.spec.sensor in self.views.unmatched  # before this view: logged on a change only
            try:
                seq = self.views.publish(
                    depth,
                    fx,
                    fy,
                    cx,
                    cy,
                    world_M_sensor,
                    stamp=time.time() if self.params.restamp else t_img,
                    noise=self.params.noise,
                    sensor=cam.spec.sensor,
                )
            except (ValueError, GraspSearchError, zenoh.ZError) as e:
                self._refuse(cam.spec.image_topic, f"the view could not be published: {e}")
                continue
            self.views_published += 1
            self._note_match(cam.spec.sensor, unheard)
            cam.fresh_seq = seq
            cam.last_view = now
            if self._first_fresh is None:
                self._first_fresh = now
            break  # the images older than this one are superseded
        cam.pending.extend(keep[::-1])

    @property
    def unheard(self) -> set[str]:
        """The cameras whose latest view went out with no service instance subscribed."""
        return set(self.views.unmatched)

    def _note_match(self, sensor: str, was_unheard: bool) -> None:
        """Log once when a camera's views start going out with no service instance subscribed (nothing
        holds them, so no plan can use them), and once when one subscribes again."""
        unheard = sensor in self.views.unmatched
        if unheard and not was_unheard:
            key = keys.view_key(self.views.prefix, self.params.scene, sensor)
            self.log.warning(
                "views of %s go out with no service instance subscribed to %s: none holds them until "
                "a service with this prefix and a route to this router is up",
                sensor,
                key,
                extra={"sensor": sensor, "key": key},
            )
        elif was_unheard and not unheard:
            self.log.info("views of %s reach a service instance again", sensor, extra={"sensor": sensor})

    def _hold(self, cam: _Camera, keep: list, img, received: float, now: float, why: str, kind: str) -> None:
        """Keep an image that waits for something (in ``keep``), or refuse it when it waited too long."""
        if now - received > self.params.pending_s:
            self._refuse(cam.spec.image_topic, why, kind)
        else:
            keep.append((img, received))

    def _world_M_sensor(self, frame_id: str) -> np.ndarray | None:
        if self.params.world_M_sensor is not None:
            return np.asarray(self.params.world_M_sensor, dtype=np.float64)
        try:
            return self.tf.lookup(self.params.world_frame, frame_id)
        except ValueError:
            return None

    # -- plans --------------------------------------------------------------------------------------
    def _maybe_plan(self) -> None:
        fresh = [c for c in self.cameras if c.fresh_seq is not None]
        if not fresh:
            return
        complete = len(fresh) == len(self.cameras)
        waited = (
            self._first_fresh is not None
            and time.monotonic() - self._first_fresh >= self.params.plan_period_s
        )
        if complete or waited:
            views = tuple((c.spec.sensor, int(c.fresh_seq)) for c in fresh)
            for c in self.cameras:
                c.fresh_seq = None
            self._first_fresh = None
            self.plan(views)

    def _wait_held(self, views: tuple[tuple[str, int], ...], timeout_s: float) -> bool:
        """Wait until the service holds the views (sensor, seq) or newer ones of the same sensors."""
        end = time.monotonic() + timeout_s
        want = dict(views)
        while time.monotonic() < end:
            if any(getattr(e, "sensor", None) in want for e in self.views.errors):
                return False  # the service said why it does not hold one of them
            try:
                st = self.client.scene_status(self.params.scene, timeout_s=max(end - time.monotonic(), 0.05))
                held = {v.sensor: v.seq for v in st.views}
                if all(s in held and held[s] >= q for s, q in want.items()):
                    return True
            except UnknownSceneError:
                pass
            except GraspSearchError as e:
                self.log.warning("status query failed: %s", e, extra={"error": str(e)})
            time.sleep(0.005)
        return False

    def plan(self, views: tuple[tuple[str, int], ...]) -> PublishedPlan | None:
        """Ask for a plan on the scene holding ``views`` and publish its grasps; None when no answer."""
        p = self.params
        if not self._wait_held(views, min(5.0, p.deadline_s)):
            for err in list(self.views.errors):
                self._refuse(p.scene, f"the service refused a view: {err.message}")
            self.views.errors.clear()
            self._refuse(p.scene, f"the service does not hold the views {list(views)} yet; not planning")
            return None
        try:
            reply = self.client.plan(p.scene, k=p.k, deadline_s=p.deadline_s)
        except NotGraspableError as e:
            stamp = time.time()
            out = PublishedPlan(None, p.world_frame, stamp, views, reason=f"{e.status}: {e.reason}")
            self._publish([], p.world_frame, stamp)
            self.log.info(
                "%s not graspable: %s", p.scene, e.reason, extra={"scene": p.scene, "reason": e.reason}
            )
            self.published.append(out)
            return out
        except GraspSearchError as e:
            self._refuse(p.scene, f"plan failed: {e}")
            return None
        # the poses are in the frame the views were placed in: the bridge's world frame
        frame_id = p.world_frame
        theirs = getattr(reply, "frame_id", None)
        if theirs and theirs != frame_id and f"frame:{theirs}" not in self._said:
            self._said.add(f"frame:{theirs}")
            self.log.warning(
                "the service labels its plans %r, but the views it planned on were placed in %r (the "
                "bridge's --world-frame): publishing them in %r; give the service --frame-id %s",
                theirs, frame_id, frame_id, frame_id,
            )  # fmt: skip
        stamp = float(getattr(reply, "stamp", 0.0) or time.time())
        hand = self.gripper
        if getattr(reply, "gripper", None) is not None:  # the hand the service planned for (protocol 1.2)
            from service.convert import gripper_from_msg

            hand = gripper_from_msg(reply.gripper)
        self._publish(list(reply.grasps), frame_id, stamp, hand)
        out = PublishedPlan(reply, frame_id, stamp, views)
        self.published.append(out)
        self.log.info(
            "%s revision %d: %d grasps published",
            p.scene,
            reply.revision,
            len(reply.grasps),
            extra={"scene": p.scene, "grasps": len(reply.grasps), "revision": reply.revision},
        )
        return out

    def _publish(self, grasps: list, frame_id: str, stamp: float, gripper=None) -> None:
        self.grasp_pub.publish(rm.grasp_pose_array(self.typestore, grasps, frame_id, stamp))
        hand = self.gripper if gripper is None else gripper
        self.marker_pub.publish(rm.grasp_markers(self.typestore, grasps, hand, frame_id, stamp))

    def run(self, stop) -> None:
        """``step`` until ``stop`` (a ``threading.Event``) is set."""
        while not stop.is_set():
            self.step()

    def close(self) -> None:
        for ent in (self.client, self.views, self.node):
            try:
                ent.close()
            except (zenoh.ZError, GraspSearchError):
                pass
