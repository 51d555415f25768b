from google.protobuf.internal import containers as _containers
from google.protobuf.internal import enum_type_wrapper as _enum_type_wrapper
from google.protobuf import descriptor as _descriptor
from google.protobuf import message as _message
from collections.abc import Iterable as _Iterable, Mapping as _Mapping
from typing import ClassVar as _ClassVar, Optional as _Optional, Union as _Union

DESCRIPTOR: _descriptor.FileDescriptor

class Vec3(_message.Message):
    __slots__ = ("x", "y", "z")
    X_FIELD_NUMBER: _ClassVar[int]
    Y_FIELD_NUMBER: _ClassVar[int]
    Z_FIELD_NUMBER: _ClassVar[int]
    x: float
    y: float
    z: float
    def __init__(self, x: _Optional[float] = ..., y: _Optional[float] = ..., z: _Optional[float] = ...) -> None: ...

class Quaternion(_message.Message):
    __slots__ = ("x", "y", "z", "w")
    X_FIELD_NUMBER: _ClassVar[int]
    Y_FIELD_NUMBER: _ClassVar[int]
    Z_FIELD_NUMBER: _ClassVar[int]
    W_FIELD_NUMBER: _ClassVar[int]
    x: float
    y: float
    z: float
    w: float
    def __init__(self, x: _Optional[float] = ..., y: _Optional[float] = ..., z: _Optional[float] = ..., w: _Optional[float] = ...) -> None: ...

class Pose(_message.Message):
    __slots__ = ("position", "orientation")
    POSITION_FIELD_NUMBER: _ClassVar[int]
    ORIENTATION_FIELD_NUMBER: _ClassVar[int]
    position: Vec3
    orientation: Quaternion
    def __init__(self, position: _Optional[_Union[Vec3, _Mapping]] = ..., orientation: _Optional[_Union[Quaternion, _Mapping]] = ...) -> None: ...

class Box(_message.Message):
    __slots__ = ("min", "max")
    MIN_FIELD_NUMBER: _ClassVar[int]
    MAX_FIELD_NUMBER: _ClassVar[int]
    min: Vec3
    max: Vec3
    def __init__(self, min: _Optional[_Union[Vec3, _Mapping]] = ..., max: _Optional[_Union[Vec3, _Mapping]] = ...) -> None: ...

class Intrinsics(_message.Message):
    __slots__ = ("fx", "fy", "cx", "cy")
    FX_FIELD_NUMBER: _ClassVar[int]
    FY_FIELD_NUMBER: _ClassVar[int]
    CX_FIELD_NUMBER: _ClassVar[int]
    CY_FIELD_NUMBER: _ClassVar[int]
    fx: float
    fy: float
    cx: float
    cy: float
    def __init__(self, fx: _Optional[float] = ..., fy: _Optional[float] = ..., cx: _Optional[float] = ..., cy: _Optional[float] = ...) -> None: ...

class PointCloud(_message.Message):
    __slots__ = ("num_points", "xyz", "rgb")
    NUM_POINTS_FIELD_NUMBER: _ClassVar[int]
    XYZ_FIELD_NUMBER: _ClassVar[int]
    RGB_FIELD_NUMBER: _ClassVar[int]
    num_points: int
    xyz: bytes
    rgb: bytes
    def __init__(self, num_points: _Optional[int] = ..., xyz: _Optional[bytes] = ..., rgb: _Optional[bytes] = ...) -> None: ...

class DepthImage(_message.Message):
    __slots__ = ("width", "height", "encoding", "data", "depth_scale", "intrinsics")
    class Encoding(int, metaclass=_enum_type_wrapper.EnumTypeWrapper):
        __slots__ = ()
        UINT16: _ClassVar[DepthImage.Encoding]
        FLOAT32: _ClassVar[DepthImage.Encoding]
    UINT16: DepthImage.Encoding
    FLOAT32: DepthImage.Encoding
    WIDTH_FIELD_NUMBER: _ClassVar[int]
    HEIGHT_FIELD_NUMBER: _ClassVar[int]
    ENCODING_FIELD_NUMBER: _ClassVar[int]
    DATA_FIELD_NUMBER: _ClassVar[int]
    DEPTH_SCALE_FIELD_NUMBER: _ClassVar[int]
    INTRINSICS_FIELD_NUMBER: _ClassVar[int]
    width: int
    height: int
    encoding: DepthImage.Encoding
    data: bytes
    depth_scale: float
    intrinsics: Intrinsics
    def __init__(self, width: _Optional[int] = ..., height: _Optional[int] = ..., encoding: _Optional[_Union[DepthImage.Encoding, str]] = ..., data: _Optional[bytes] = ..., depth_scale: _Optional[float] = ..., intrinsics: _Optional[_Union[Intrinsics, _Mapping]] = ...) -> None: ...

class DetectGraspsRequest(_message.Message):
    __slots__ = ("point_cloud", "depth_image", "camera_to_world", "workspace", "max_grasps", "min_score", "max_gripper_width", "disable_collision_detection", "balanced_sampling", "keep_instance_ids", "instance_mask", "request_id", "num_seeds", "grasps_per_seed", "return_objects")
    POINT_CLOUD_FIELD_NUMBER: _ClassVar[int]
    DEPTH_IMAGE_FIELD_NUMBER: _ClassVar[int]
    CAMERA_TO_WORLD_FIELD_NUMBER: _ClassVar[int]
    WORKSPACE_FIELD_NUMBER: _ClassVar[int]
    MAX_GRASPS_FIELD_NUMBER: _ClassVar[int]
    MIN_SCORE_FIELD_NUMBER: _ClassVar[int]
    MAX_GRIPPER_WIDTH_FIELD_NUMBER: _ClassVar[int]
    DISABLE_COLLISION_DETECTION_FIELD_NUMBER: _ClassVar[int]
    BALANCED_SAMPLING_FIELD_NUMBER: _ClassVar[int]
    KEEP_INSTANCE_IDS_FIELD_NUMBER: _ClassVar[int]
    INSTANCE_MASK_FIELD_NUMBER: _ClassVar[int]
    REQUEST_ID_FIELD_NUMBER: _ClassVar[int]
    NUM_SEEDS_FIELD_NUMBER: _ClassVar[int]
    GRASPS_PER_SEED_FIELD_NUMBER: _ClassVar[int]
    RETURN_OBJECTS_FIELD_NUMBER: _ClassVar[int]
    point_cloud: PointCloud
    depth_image: DepthImage
    camera_to_world: Pose
    workspace: Box
    max_grasps: int
    min_score: float
    max_gripper_width: float
    disable_collision_detection: bool
    balanced_sampling: bool
    keep_instance_ids: _containers.RepeatedScalarFieldContainer[int]
    instance_mask: bytes
    request_id: str
    num_seeds: int
    grasps_per_seed: int
    return_objects: bool
    def __init__(self, point_cloud: _Optional[_Union[PointCloud, _Mapping]] = ..., depth_image: _Optional[_Union[DepthImage, _Mapping]] = ..., camera_to_world: _Optional[_Union[Pose, _Mapping]] = ..., workspace: _Optional[_Union[Box, _Mapping]] = ..., max_grasps: _Optional[int] = ..., min_score: _Optional[float] = ..., max_gripper_width: _Optional[float] = ..., disable_collision_detection: _Optional[bool] = ..., balanced_sampling: _Optional[bool] = ..., keep_instance_ids: _Optional[_Iterable[int]] = ..., instance_mask: _Optional[bytes] = ..., request_id: _Optional[str] = ..., num_seeds: _Optional[int] = ..., grasps_per_seed: _Optional[int] = ..., return_objects: _Optional[bool] = ...) -> None: ...

class DetectedObject(_message.Message):
    __slots__ = ("id", "num_points", "centroid", "bounds")
    ID_FIELD_NUMBER: _ClassVar[int]
    NUM_POINTS_FIELD_NUMBER: _ClassVar[int]
    CENTROID_FIELD_NUMBER: _ClassVar[int]
    BOUNDS_FIELD_NUMBER: _ClassVar[int]
    id: int
    num_points: int
    centroid: Vec3
    bounds: Box
    def __init__(self, id: _Optional[int] = ..., num_points: _Optional[int] = ..., centroid: _Optional[_Union[Vec3, _Mapping]] = ..., bounds: _Optional[_Union[Box, _Mapping]] = ...) -> None: ...

class Grasp(_message.Message):
    __slots__ = ("score", "width", "height", "depth", "position", "orientation", "approach", "closing", "object_id")
    SCORE_FIELD_NUMBER: _ClassVar[int]
    WIDTH_FIELD_NUMBER: _ClassVar[int]
    HEIGHT_FIELD_NUMBER: _ClassVar[int]
    DEPTH_FIELD_NUMBER: _ClassVar[int]
    POSITION_FIELD_NUMBER: _ClassVar[int]
    ORIENTATION_FIELD_NUMBER: _ClassVar[int]
    APPROACH_FIELD_NUMBER: _ClassVar[int]
    CLOSING_FIELD_NUMBER: _ClassVar[int]
    OBJECT_ID_FIELD_NUMBER: _ClassVar[int]
    score: float
    width: float
    height: float
    depth: float
    position: Vec3
    orientation: Quaternion
    approach: Vec3
    closing: Vec3
    object_id: int
    def __init__(self, score: _Optional[float] = ..., width: _Optional[float] = ..., height: _Optional[float] = ..., depth: _Optional[float] = ..., position: _Optional[_Union[Vec3, _Mapping]] = ..., orientation: _Optional[_Union[Quaternion, _Mapping]] = ..., approach: _Optional[_Union[Vec3, _Mapping]] = ..., closing: _Optional[_Union[Vec3, _Mapping]] = ..., object_id: _Optional[int] = ...) -> None: ...

class DetectGraspsResponse(_message.Message):
    __slots__ = ("grasps", "frame_id", "model_name", "model_version", "timings_ms", "request_id", "objects")
    class TimingsMsEntry(_message.Message):
        __slots__ = ("key", "value")
        KEY_FIELD_NUMBER: _ClassVar[int]
        VALUE_FIELD_NUMBER: _ClassVar[int]
        key: str
        value: float
        def __init__(self, key: _Optional[str] = ..., value: _Optional[float] = ...) -> None: ...
    GRASPS_FIELD_NUMBER: _ClassVar[int]
    FRAME_ID_FIELD_NUMBER: _ClassVar[int]
    MODEL_NAME_FIELD_NUMBER: _ClassVar[int]
    MODEL_VERSION_FIELD_NUMBER: _ClassVar[int]
    TIMINGS_MS_FIELD_NUMBER: _ClassVar[int]
    REQUEST_ID_FIELD_NUMBER: _ClassVar[int]
    OBJECTS_FIELD_NUMBER: _ClassVar[int]
    grasps: _containers.RepeatedCompositeFieldContainer[Grasp]
    frame_id: str
    model_name: str
    model_version: str
    timings_ms: _containers.ScalarMap[str, float]
    request_id: str
    objects: _containers.RepeatedCompositeFieldContainer[DetectedObject]
    def __init__(self, grasps: _Optional[_Iterable[_Union[Grasp, _Mapping]]] = ..., frame_id: _Optional[str] = ..., model_name: _Optional[str] = ..., model_version: _Optional[str] = ..., timings_ms: _Optional[_Mapping[str, float]] = ..., request_id: _Optional[str] = ..., objects: _Optional[_Iterable[_Union[DetectedObject, _Mapping]]] = ...) -> None: ...

class GetModelInfoRequest(_message.Message):
    __slots__ = ()
    def __init__(self) -> None: ...

class ModelDescription(_message.Message):
    __slots__ = ("name", "version", "config_json", "kind")
    NAME_FIELD_NUMBER: _ClassVar[int]
    VERSION_FIELD_NUMBER: _ClassVar[int]
    CONFIG_JSON_FIELD_NUMBER: _ClassVar[int]
    KIND_FIELD_NUMBER: _ClassVar[int]
    name: str
    version: str
    config_json: str
    kind: str
    def __init__(self, name: _Optional[str] = ..., version: _Optional[str] = ..., config_json: _Optional[str] = ..., kind: _Optional[str] = ...) -> None: ...

class GripperSpec(_message.Message):
    __slots__ = ("name", "max_width", "height", "finger_width", "depth_base", "finger_length", "approach_distance")
    NAME_FIELD_NUMBER: _ClassVar[int]
    MAX_WIDTH_FIELD_NUMBER: _ClassVar[int]
    HEIGHT_FIELD_NUMBER: _ClassVar[int]
    FINGER_WIDTH_FIELD_NUMBER: _ClassVar[int]
    DEPTH_BASE_FIELD_NUMBER: _ClassVar[int]
    FINGER_LENGTH_FIELD_NUMBER: _ClassVar[int]
    APPROACH_DISTANCE_FIELD_NUMBER: _ClassVar[int]
    name: str
    max_width: float
    height: float
    finger_width: float
    depth_base: float
    finger_length: float
    approach_distance: float
    def __init__(self, name: _Optional[str] = ..., max_width: _Optional[float] = ..., height: _Optional[float] = ..., finger_width: _Optional[float] = ..., depth_base: _Optional[float] = ..., finger_length: _Optional[float] = ..., approach_distance: _Optional[float] = ...) -> None: ...

class InputLimits(_message.Message):
    __slots__ = ("max_points", "max_depth_pixels", "max_grasps", "default_max_grasps", "max_seeds", "max_range_m", "max_grasps_per_seed", "default_grasps_per_seed", "default_num_seeds")
    MAX_POINTS_FIELD_NUMBER: _ClassVar[int]
    MAX_DEPTH_PIXELS_FIELD_NUMBER: _ClassVar[int]
    MAX_GRASPS_FIELD_NUMBER: _ClassVar[int]
    DEFAULT_MAX_GRASPS_FIELD_NUMBER: _ClassVar[int]
    MAX_SEEDS_FIELD_NUMBER: _ClassVar[int]
    MAX_RANGE_M_FIELD_NUMBER: _ClassVar[int]
    MAX_GRASPS_PER_SEED_FIELD_NUMBER: _ClassVar[int]
    DEFAULT_GRASPS_PER_SEED_FIELD_NUMBER: _ClassVar[int]
    DEFAULT_NUM_SEEDS_FIELD_NUMBER: _ClassVar[int]
    max_points: int
    max_depth_pixels: int
    max_grasps: int
    default_max_grasps: int
    max_seeds: int
    max_range_m: float
    max_grasps_per_seed: int
    default_grasps_per_seed: int
    default_num_seeds: int
    def __init__(self, max_points: _Optional[int] = ..., max_depth_pixels: _Optional[int] = ..., max_grasps: _Optional[int] = ..., default_max_grasps: _Optional[int] = ..., max_seeds: _Optional[int] = ..., max_range_m: _Optional[float] = ..., max_grasps_per_seed: _Optional[int] = ..., default_grasps_per_seed: _Optional[int] = ..., default_num_seeds: _Optional[int] = ...) -> None: ...

class ModelInfo(_message.Message):
    __slots__ = ("models", "gripper", "limits", "server_version")
    MODELS_FIELD_NUMBER: _ClassVar[int]
    GRIPPER_FIELD_NUMBER: _ClassVar[int]
    LIMITS_FIELD_NUMBER: _ClassVar[int]
    SERVER_VERSION_FIELD_NUMBER: _ClassVar[int]
    models: _containers.RepeatedCompositeFieldContainer[ModelDescription]
    gripper: GripperSpec
    limits: InputLimits
    server_version: str
    def __init__(self, models: _Optional[_Iterable[_Union[ModelDescription, _Mapping]]] = ..., gripper: _Optional[_Union[GripperSpec, _Mapping]] = ..., limits: _Optional[_Union[InputLimits, _Mapping]] = ..., server_version: _Optional[str] = ...) -> None: ...
