"""Typed stubs of the Rust extension salsa_workers._codec (workers/src/lib.rs).
tests/test_codec.py checks them against the built module.

The TypedDicts are the shapes of the dicts the codec takes and gives (the fields of the
schemas in dataset_schema/src/work.rs and bundle.rs); they exist for type checkers only.
The work records' dicts take exactly their keys: a missing or unknown key is an error."""

from typing import Any, TypedDict

FORMAT_VERSION: str
WORK_ITEM_SCHEMA: str
WORK_RESULT_SCHEMA: str
# the fields of salsa_msgs/Person and salsa_msgs/Pair, in order
PERSON_KEYS: list[str]
PAIR_KEYS: list[str]
# dataset_schema/src/definitions.rs
OBJECT_CATEGORIES: list[str]
PAIR_KINDS: list[str]
CONTRASTS: list[str]
STATUS_NAMES: list[str]
MIN_PSNR_OUTSIDE_DB: float
PSNR_IDENTICAL_DB: float
VERIFY_DILATE_PX: int
VERIFY_SCORE: float
VERIFY_IOU: float
PERSON_EDGE_PX: int
BYSTANDER_MARGIN_PX: int
BYSTANDER_IOU: float
DROP_REASONS: list[str]
RELEVANCE_REASONS: list[str]
PLACEMENTS: list[str]
GROUND_SOURCES: list[str]
CONTACT_SOURCES: list[str]
JUDGE_ROLES: list[str]
INTRINSICS_SOURCES: list[str]
MOUNT_SOURCES: list[str]
HEARTBEAT_SECS: float
IDENTITY_MISMATCH: str
ZENOH_SESSION_SETTINGS: list[tuple[str, str]]
# dataset_schema/robots.toml, prompts/*.toml
ROBOT_PROFILES_TOML: str
PROMPTS_OBJECTS_TOML: str
PROMPTS_APPEARANCE_TOML: str

class SchemaError(ValueError): ...

# Generated from the declaration of the work records (dataset_schema/src/work.rs): this block
# is `_codec.typed_dict_stubs()`, and tests/test_codec.py checks it is.
class CameraModel(TypedDict):
    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    mount_xyz: list[float]  # camera body in base_link, m
    mount_rpy: list[float]  # rad
    base_height_m: float  # base_link above the ground plane
    intrinsics_source: str  # profile, config, camera_info or fitted (definitions.rs, INTRINSICS_SOURCES)
    mount_source: str  # profile, config or fitted (MOUNT_SOURCES)

class NearbyImage(TypedDict):
    stamp_ns: int
    image_format: str  # as the source bag says (jpeg)
    image: bytes  # the camera bytes, untouched; empty: ask the orchestrator (salsa/J/nearby)

class WorkItem(TypedDict):
    item_id: str  # stable: <bag>/<frame index>
    bag: str
    frame_index: int
    stamp_ns: int
    dataset_seed: int
    waypoints: list[list[float]]  # robot frame at stamp_ns, m and rad
    camera: CameraModel
    image_format: str  # as the source bag says (jpeg)
    image: bytes  # the camera bytes, untouched
    options_json: str  # worker options (relevance thresholds, the build's identity), JSON object
    obstacles_x: list[float]  # the frame's kept LiDAR points (as /salsa/obstacles), base_link at stamp_ns, m
    obstacles_y: list[float]
    nearby: list[NearbyImage]  # frames of the same bag within [build] nearby_seconds, in time order

class Pair(TypedDict):
    pair_id: str
    variant: str
    kind: str  # object, appearance, contrast
    category: str  # object category, empty otherwise
    attributes: list[str]  # what changed (appearance)
    contrast: str  # low, original, high; empty otherwise
    boxes: list[list[float]]  # one [x0, y0, x1, y1] per edited person, pixels
    path_distance: list[float]  # m, per edited person
    saliency_person: float  # delta E of the person against its surroundings
    saliency_edited: float  # the same of the edited region
    prompt_id: str
    prompt_version: str
    seed: int
    psnr_outside_mask: float  # dB, 100 when identical
    seam: float  # gradient along the edit's border over its surroundings'; 0: no edit
    real_fill_share: float  # share of the removal hole filled from nearby frames' pixels; 0: none, or no removal
    off_surface_share: float  # share of the removal's image fill unlike the surfaces beside the hole in its rows; 0: no image fill
    verified: bool
    drop_reason: str
    patch: tuple[int, int, int, int]  # the rectangle of the frame holding every pixel the edit changed (SPEC.md, "Pairs")
    patch_png: bytes  # the edited pixels of the patch, lossless; empty when dropped
    mask_png: bytes  # edit mask over the patch, 255 inside; empty when dropped
    cloned_share: float  # share of the removal's image fill that copies one place of the frame (its largest copied set of textured tiles, measures.py); 0: no image fill

class Verdict(TypedDict):
    variant: str  # the pair whose edited scene was judged
    judge: str  # the judge's backend name
    role: str  # detector (the pipeline's own), judge (a model of another family) or remains (definitions.rs, JUDGE_ROLES)
    person: bool  # whether it still saw a person there
    score: float  # its score; for remains, the share of the hole that leftover person pixels make up

class PlacedObject(TypedDict):
    variant: str  # the object pair
    category: str
    height_m: float  # m, the object's real height
    height_px: float  # its height in pixels at distance_m
    distance_m: float  # m, from the camera to the contact along the optical axis
    source: str  # renderer, exemplar:<file> or the generative model's name

class Person(TypedDict):
    box: list[float]  # x0, y0, x1, y1, pixels
    score: float  # the detector's score
    relevant: bool  # whether the person matters to the robot's next moves
    reason: str | None  # why not (definitions.rs, RELEVANCE_REASONS); none when relevant
    ground: list[float] | None  # ground contact in base_link at the frame's time, m
    path_distance: float | None  # m from the recorded path
    ground_source: str | None  # what placed the ground contact (GROUND_SOURCES)
    placement: str | None  # how sure the ground contact is (PLACEMENTS)
    lidar_distance: float | None  # m, to the LiDAR-placed person
    camera_distance: float | None  # m, to the back-projected contact pixel
    disagreement: float | None  # m, the two placements' difference
    feet_visible: bool | None  # whether the feet are in view; none: not looked at
    contact_px: list[float] | None  # the contact pixel (u, v)
    contact_source: str | None  # what found it (landmarks, mask, box)
    judged: list[Verdict]  # per pair that edits this person, each judge's verdict
    objects: list[PlacedObject]  # per object pair that replaces this person, what stood in their place

class WorkResult(TypedDict):
    item_id: str
    worker_id: str
    status: int
    reason: str
    people: list[Person]  # every detection with its relevance decision, in detection order
    backends_json: str  # detector, segmenter, editor: name, version, weights hash
    timings_json: str  # seconds per stage
    pairs: list[Pair]  # verified and dropped pairs (see verified, drop_reason)

class PairBundle(TypedDict):
    meta: dict[str, Any]
    frame: dict[str, Any]
    original_format: str
    original: bytes
    patch_png: bytes  # where meta["patch"] says; the whole frame when it is None (1.x)
    mask_png: bytes

class FrameBundle(TypedDict):
    frame: dict[str, Any]
    image_format: str
    image: bytes
    people: list[Person] | None

def decode_work_item(data: bytes) -> WorkItem: ...
def encode_work_item(item: WorkItem) -> bytes: ...
def decode_work_result(data: bytes) -> WorkResult: ...
def encode_work_result(result: WorkResult) -> bytes: ...
def decode_frame(data: bytes) -> dict[str, Any]: ...
def mount_rotation(rpy: tuple[float, float, float] | list[float]) -> list[list[float]]: ...
def check_bag_name(name: str) -> None: ...
def check_pair_id(id: str) -> None: ...
def derive_seed(dataset_seed: int, bag: str, frame_index: int, variant: str) -> int: ...
def pair_id(bag: str, frame_index: int, stamp_ns: int, variant: str, dataset_seed: int, backends_json: str) -> str: ...
def decode_pair_bundle(data: bytes) -> PairBundle: ...
def typed_dict_stubs() -> str: ...
def decode_frame_bundle(data: bytes) -> FrameBundle: ...

class Dataset:
    """A dataset opened for reading (frames.mcap and, when built, pairs.mcap), memory-mapped
    and indexed; images decoded to pixels in Rust on every core."""

    path: str
    def __init__(self, path: str) -> None: ...
    def num_pairs(self) -> int: ...
    def num_frames(self) -> int: ...
    def frame_keys(self) -> list[tuple[str, int]]: ...
    def pair_ids(self) -> list[str]: ...
    def pair_index(self, pair_id: str) -> int: ...
    def pair_meta(self, i: int) -> dict[str, Any]: ...
    def frame_meta(self, bag: str, index: int) -> dict[str, Any]: ...
    def frame_people(self, bag: str, index: int) -> list[Person] | None: ...
    def filter(self, kind: str | None = None, category: str | None = None, attribute: str | None = None, tier: str | None = None,
               bag: str | None = None) -> list[int]: ...
    def pair_raw(self, i: int) -> tuple[bytes, bytes, bytes]: ...
    def frame_raw(self, bag: str, index: int) -> tuple[str, bytes]: ...
    def frame_pose(self, bag: str, index: int) -> tuple[float, float, float]: ...
    def pair_pixels(self, indices: list[int]) -> list[list[tuple[bytes, tuple[int, int, int]]]]: ...
    def frame_pixels(self, keys: list[tuple[str, int]]) -> list[tuple[bytes, tuple[int, int, int]]]: ...
