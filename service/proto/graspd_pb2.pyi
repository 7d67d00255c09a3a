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

class PointCloud(_message.Message):
    __slots__ = ("points", "rgb", "frame", "camera_pose", "depth")
    POINTS_FIELD_NUMBER: _ClassVar[int]
    RGB_FIELD_NUMBER: _ClassVar[int]
    FRAME_FIELD_NUMBER: _ClassVar[int]
    CAMERA_POSE_FIELD_NUMBER: _ClassVar[int]
    DEPTH_FIELD_NUMBER: _ClassVar[int]
    points: bytes
    rgb: bytes
    frame: str
    camera_pose: Pose
    depth: DepthImage
    def __init__(self, points: _Optional[bytes] = ..., rgb: _Optional[bytes] = ..., frame: _Optional[str] = ..., camera_pose: _Optional[_Union[Pose, _Mapping]] = ..., depth: _Optional[_Union[DepthImage, _Mapping]] = ...) -> None: ...

class Intrinsics(_message.Message):
    __slots__ = ("fx", "fy", "cx", "cy", "width", "height")
    FX_FIELD_NUMBER: _ClassVar[int]
    FY_FIELD_NUMBER: _ClassVar[int]
    CX_FIELD_NUMBER: _ClassVar[int]
    CY_FIELD_NUMBER: _ClassVar[int]
    WIDTH_FIELD_NUMBER: _ClassVar[int]
    HEIGHT_FIELD_NUMBER: _ClassVar[int]
    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int
    def __init__(self, fx: _Optional[float] = ..., fy: _Optional[float] = ..., cx: _Optional[float] = ..., cy: _Optional[float] = ..., width: _Optional[int] = ..., height: _Optional[int] = ...) -> None: ...

class DepthImage(_message.Message):
    __slots__ = ("data", "encoding", "depth_scale", "intrinsics", "rgb")
    class Encoding(int, metaclass=_enum_type_wrapper.EnumTypeWrapper):
        __slots__ = ()
        ENCODING_UNSPECIFIED: _ClassVar[DepthImage.Encoding]
        UINT16: _ClassVar[DepthImage.Encoding]
        FLOAT32: _ClassVar[DepthImage.Encoding]
    ENCODING_UNSPECIFIED: DepthImage.Encoding
    UINT16: DepthImage.Encoding
    FLOAT32: DepthImage.Encoding
    DATA_FIELD_NUMBER: _ClassVar[int]
    ENCODING_FIELD_NUMBER: _ClassVar[int]
    DEPTH_SCALE_FIELD_NUMBER: _ClassVar[int]
    INTRINSICS_FIELD_NUMBER: _ClassVar[int]
    RGB_FIELD_NUMBER: _ClassVar[int]
    data: bytes
    encoding: DepthImage.Encoding
    depth_scale: float
    intrinsics: Intrinsics
    rgb: bytes
    def __init__(self, data: _Optional[bytes] = ..., encoding: _Optional[_Union[DepthImage.Encoding, str]] = ..., depth_scale: _Optional[float] = ..., intrinsics: _Optional[_Union[Intrinsics, _Mapping]] = ..., rgb: _Optional[bytes] = ...) -> None: ...

class Workspace(_message.Message):
    __slots__ = ("lower", "upper")
    LOWER_FIELD_NUMBER: _ClassVar[int]
    UPPER_FIELD_NUMBER: _ClassVar[int]
    lower: Vec3
    upper: Vec3
    def __init__(self, lower: _Optional[_Union[Vec3, _Mapping]] = ..., upper: _Optional[_Union[Vec3, _Mapping]] = ...) -> None: ...

class GripperGeometry(_message.Message):
    __slots__ = ("name", "min_width", "max_width", "finger_length", "finger_thickness", "finger_breadth", "palm_depth", "palm_span", "palm_breadth", "pad_length")
    NAME_FIELD_NUMBER: _ClassVar[int]
    MIN_WIDTH_FIELD_NUMBER: _ClassVar[int]
    MAX_WIDTH_FIELD_NUMBER: _ClassVar[int]
    FINGER_LENGTH_FIELD_NUMBER: _ClassVar[int]
    FINGER_THICKNESS_FIELD_NUMBER: _ClassVar[int]
    FINGER_BREADTH_FIELD_NUMBER: _ClassVar[int]
    PALM_DEPTH_FIELD_NUMBER: _ClassVar[int]
    PALM_SPAN_FIELD_NUMBER: _ClassVar[int]
    PALM_BREADTH_FIELD_NUMBER: _ClassVar[int]
    PAD_LENGTH_FIELD_NUMBER: _ClassVar[int]
    name: str
    min_width: float
    max_width: float
    finger_length: float
    finger_thickness: float
    finger_breadth: float
    palm_depth: float
    palm_span: float
    palm_breadth: float
    pad_length: float
    def __init__(self, name: _Optional[str] = ..., min_width: _Optional[float] = ..., max_width: _Optional[float] = ..., finger_length: _Optional[float] = ..., finger_thickness: _Optional[float] = ..., finger_breadth: _Optional[float] = ..., palm_depth: _Optional[float] = ..., palm_span: _Optional[float] = ..., palm_breadth: _Optional[float] = ..., pad_length: _Optional[float] = ...) -> None: ...

class Gripper(_message.Message):
    __slots__ = ("preset", "geometry")
    PRESET_FIELD_NUMBER: _ClassVar[int]
    GEOMETRY_FIELD_NUMBER: _ClassVar[int]
    preset: str
    geometry: GripperGeometry
    def __init__(self, preset: _Optional[str] = ..., geometry: _Optional[_Union[GripperGeometry, _Mapping]] = ...) -> None: ...

class FilterOptions(_message.Message):
    __slots__ = ("outlier_radius", "outlier_mean_distance", "outlier_min_neighbors")
    OUTLIER_RADIUS_FIELD_NUMBER: _ClassVar[int]
    OUTLIER_MEAN_DISTANCE_FIELD_NUMBER: _ClassVar[int]
    OUTLIER_MIN_NEIGHBORS_FIELD_NUMBER: _ClassVar[int]
    outlier_radius: float
    outlier_mean_distance: float
    outlier_min_neighbors: int
    def __init__(self, outlier_radius: _Optional[float] = ..., outlier_mean_distance: _Optional[float] = ..., outlier_min_neighbors: _Optional[int] = ...) -> None: ...

class SegmentationOptions(_message.Message):
    __slots__ = ("method", "plane_distance", "plane_iterations", "min_height", "patch_size", "normal_radius", "concavity_tolerance_deg", "adjacency_distance", "dbscan_eps", "dbscan_min_points", "min_points", "max_mean_height", "step_tolerance", "color_distance", "merge_concave_depth", "body_depth")
    METHOD_FIELD_NUMBER: _ClassVar[int]
    PLANE_DISTANCE_FIELD_NUMBER: _ClassVar[int]
    PLANE_ITERATIONS_FIELD_NUMBER: _ClassVar[int]
    MIN_HEIGHT_FIELD_NUMBER: _ClassVar[int]
    PATCH_SIZE_FIELD_NUMBER: _ClassVar[int]
    NORMAL_RADIUS_FIELD_NUMBER: _ClassVar[int]
    CONCAVITY_TOLERANCE_DEG_FIELD_NUMBER: _ClassVar[int]
    ADJACENCY_DISTANCE_FIELD_NUMBER: _ClassVar[int]
    DBSCAN_EPS_FIELD_NUMBER: _ClassVar[int]
    DBSCAN_MIN_POINTS_FIELD_NUMBER: _ClassVar[int]
    MIN_POINTS_FIELD_NUMBER: _ClassVar[int]
    MAX_MEAN_HEIGHT_FIELD_NUMBER: _ClassVar[int]
    STEP_TOLERANCE_FIELD_NUMBER: _ClassVar[int]
    COLOR_DISTANCE_FIELD_NUMBER: _ClassVar[int]
    MERGE_CONCAVE_DEPTH_FIELD_NUMBER: _ClassVar[int]
    BODY_DEPTH_FIELD_NUMBER: _ClassVar[int]
    method: str
    plane_distance: float
    plane_iterations: int
    min_height: float
    patch_size: float
    normal_radius: float
    concavity_tolerance_deg: float
    adjacency_distance: float
    dbscan_eps: float
    dbscan_min_points: int
    min_points: int
    max_mean_height: float
    step_tolerance: float
    color_distance: float
    merge_concave_depth: float
    body_depth: float
    def __init__(self, method: _Optional[str] = ..., plane_distance: _Optional[float] = ..., plane_iterations: _Optional[int] = ..., min_height: _Optional[float] = ..., patch_size: _Optional[float] = ..., normal_radius: _Optional[float] = ..., concavity_tolerance_deg: _Optional[float] = ..., adjacency_distance: _Optional[float] = ..., dbscan_eps: _Optional[float] = ..., dbscan_min_points: _Optional[int] = ..., min_points: _Optional[int] = ..., max_mean_height: _Optional[float] = ..., step_tolerance: _Optional[float] = ..., color_distance: _Optional[float] = ..., merge_concave_depth: _Optional[float] = ..., body_depth: _Optional[float] = ...) -> None: ...

class SamplingOptions(_message.Message):
    __slots__ = ("seeds_per_object", "orientations", "max_approach_angle_deg", "contact_depth", "width_margin", "complete_hidden_sides", "level_orientations", "approach_axis", "reachable_box", "proposal_weight", "candidates", "shallow_contact_depth")
    SEEDS_PER_OBJECT_FIELD_NUMBER: _ClassVar[int]
    ORIENTATIONS_FIELD_NUMBER: _ClassVar[int]
    MAX_APPROACH_ANGLE_DEG_FIELD_NUMBER: _ClassVar[int]
    CONTACT_DEPTH_FIELD_NUMBER: _ClassVar[int]
    WIDTH_MARGIN_FIELD_NUMBER: _ClassVar[int]
    COMPLETE_HIDDEN_SIDES_FIELD_NUMBER: _ClassVar[int]
    LEVEL_ORIENTATIONS_FIELD_NUMBER: _ClassVar[int]
    APPROACH_AXIS_FIELD_NUMBER: _ClassVar[int]
    REACHABLE_BOX_FIELD_NUMBER: _ClassVar[int]
    PROPOSAL_WEIGHT_FIELD_NUMBER: _ClassVar[int]
    CANDIDATES_FIELD_NUMBER: _ClassVar[int]
    SHALLOW_CONTACT_DEPTH_FIELD_NUMBER: _ClassVar[int]
    seeds_per_object: int
    orientations: int
    max_approach_angle_deg: float
    contact_depth: float
    width_margin: float
    complete_hidden_sides: bool
    level_orientations: int
    approach_axis: Vec3
    reachable_box: Workspace
    proposal_weight: float
    candidates: str
    shallow_contact_depth: float
    def __init__(self, seeds_per_object: _Optional[int] = ..., orientations: _Optional[int] = ..., max_approach_angle_deg: _Optional[float] = ..., contact_depth: _Optional[float] = ..., width_margin: _Optional[float] = ..., complete_hidden_sides: _Optional[bool] = ..., level_orientations: _Optional[int] = ..., approach_axis: _Optional[_Union[Vec3, _Mapping]] = ..., reachable_box: _Optional[_Union[Workspace, _Mapping]] = ..., proposal_weight: _Optional[float] = ..., candidates: _Optional[str] = ..., shallow_contact_depth: _Optional[float] = ...) -> None: ...

class ScoringOptions(_message.Message):
    __slots__ = ("flatness_neighbors", "nms_distance", "nms_angle_deg")
    FLATNESS_NEIGHBORS_FIELD_NUMBER: _ClassVar[int]
    NMS_DISTANCE_FIELD_NUMBER: _ClassVar[int]
    NMS_ANGLE_DEG_FIELD_NUMBER: _ClassVar[int]
    flatness_neighbors: int
    nms_distance: float
    nms_angle_deg: float
    def __init__(self, flatness_neighbors: _Optional[int] = ..., nms_distance: _Optional[float] = ..., nms_angle_deg: _Optional[float] = ...) -> None: ...

class OrderingOptions(_message.Message):
    __slots__ = ("relation_discrete", "relation_top", "relation_bottom", "class_scores", "size_small", "size_medium", "size_large", "small_max_extent", "medium_max_extent", "relation_min_probability")
    class ClassScoresEntry(_message.Message):
        __slots__ = ("key", "value")
        KEY_FIELD_NUMBER: _ClassVar[int]
        VALUE_FIELD_NUMBER: _ClassVar[int]
        key: str
        value: float
        def __init__(self, key: _Optional[str] = ..., value: _Optional[float] = ...) -> None: ...
    RELATION_DISCRETE_FIELD_NUMBER: _ClassVar[int]
    RELATION_TOP_FIELD_NUMBER: _ClassVar[int]
    RELATION_BOTTOM_FIELD_NUMBER: _ClassVar[int]
    CLASS_SCORES_FIELD_NUMBER: _ClassVar[int]
    SIZE_SMALL_FIELD_NUMBER: _ClassVar[int]
    SIZE_MEDIUM_FIELD_NUMBER: _ClassVar[int]
    SIZE_LARGE_FIELD_NUMBER: _ClassVar[int]
    SMALL_MAX_EXTENT_FIELD_NUMBER: _ClassVar[int]
    MEDIUM_MAX_EXTENT_FIELD_NUMBER: _ClassVar[int]
    RELATION_MIN_PROBABILITY_FIELD_NUMBER: _ClassVar[int]
    relation_discrete: float
    relation_top: float
    relation_bottom: float
    class_scores: _containers.ScalarMap[str, float]
    size_small: float
    size_medium: float
    size_large: float
    small_max_extent: float
    medium_max_extent: float
    relation_min_probability: float
    def __init__(self, relation_discrete: _Optional[float] = ..., relation_top: _Optional[float] = ..., relation_bottom: _Optional[float] = ..., class_scores: _Optional[_Mapping[str, float]] = ..., size_small: _Optional[float] = ..., size_medium: _Optional[float] = ..., size_large: _Optional[float] = ..., small_max_extent: _Optional[float] = ..., medium_max_extent: _Optional[float] = ..., relation_min_probability: _Optional[float] = ...) -> None: ...

class DeclineOptions(_message.Message):
    __slots__ = ("min_p_success", "check_width")
    MIN_P_SUCCESS_FIELD_NUMBER: _ClassVar[int]
    CHECK_WIDTH_FIELD_NUMBER: _ClassVar[int]
    min_p_success: float
    check_width: bool
    def __init__(self, min_p_success: _Optional[float] = ..., check_width: _Optional[bool] = ...) -> None: ...

class PlanOptions(_message.Message):
    __slots__ = ("workspace", "voxel_size", "gripper", "grasps_per_object", "max_grasps", "friction_grid", "metric_weights", "seed", "filter", "segmentation", "sampling", "scoring", "scorer", "ordering", "decline")
    WORKSPACE_FIELD_NUMBER: _ClassVar[int]
    VOXEL_SIZE_FIELD_NUMBER: _ClassVar[int]
    GRIPPER_FIELD_NUMBER: _ClassVar[int]
    GRASPS_PER_OBJECT_FIELD_NUMBER: _ClassVar[int]
    MAX_GRASPS_FIELD_NUMBER: _ClassVar[int]
    FRICTION_GRID_FIELD_NUMBER: _ClassVar[int]
    METRIC_WEIGHTS_FIELD_NUMBER: _ClassVar[int]
    SEED_FIELD_NUMBER: _ClassVar[int]
    FILTER_FIELD_NUMBER: _ClassVar[int]
    SEGMENTATION_FIELD_NUMBER: _ClassVar[int]
    SAMPLING_FIELD_NUMBER: _ClassVar[int]
    SCORING_FIELD_NUMBER: _ClassVar[int]
    SCORER_FIELD_NUMBER: _ClassVar[int]
    ORDERING_FIELD_NUMBER: _ClassVar[int]
    DECLINE_FIELD_NUMBER: _ClassVar[int]
    workspace: Workspace
    voxel_size: float
    gripper: Gripper
    grasps_per_object: int
    max_grasps: int
    friction_grid: _containers.RepeatedScalarFieldContainer[float]
    metric_weights: _containers.RepeatedScalarFieldContainer[float]
    seed: int
    filter: FilterOptions
    segmentation: SegmentationOptions
    sampling: SamplingOptions
    scoring: ScoringOptions
    scorer: str
    ordering: OrderingOptions
    decline: DeclineOptions
    def __init__(self, workspace: _Optional[_Union[Workspace, _Mapping]] = ..., voxel_size: _Optional[float] = ..., gripper: _Optional[_Union[Gripper, _Mapping]] = ..., grasps_per_object: _Optional[int] = ..., max_grasps: _Optional[int] = ..., friction_grid: _Optional[_Iterable[float]] = ..., metric_weights: _Optional[_Iterable[float]] = ..., seed: _Optional[int] = ..., filter: _Optional[_Union[FilterOptions, _Mapping]] = ..., segmentation: _Optional[_Union[SegmentationOptions, _Mapping]] = ..., sampling: _Optional[_Union[SamplingOptions, _Mapping]] = ..., scoring: _Optional[_Union[ScoringOptions, _Mapping]] = ..., scorer: _Optional[str] = ..., ordering: _Optional[_Union[OrderingOptions, _Mapping]] = ..., decline: _Optional[_Union[DeclineOptions, _Mapping]] = ...) -> None: ...

class Target(_message.Message):
    __slots__ = ("point", "object_id", "pixel", "mask", "max_distance")
    POINT_FIELD_NUMBER: _ClassVar[int]
    OBJECT_ID_FIELD_NUMBER: _ClassVar[int]
    PIXEL_FIELD_NUMBER: _ClassVar[int]
    MASK_FIELD_NUMBER: _ClassVar[int]
    MAX_DISTANCE_FIELD_NUMBER: _ClassVar[int]
    point: Vec3
    object_id: int
    pixel: Pixel
    mask: bytes
    max_distance: float
    def __init__(self, point: _Optional[_Union[Vec3, _Mapping]] = ..., object_id: _Optional[int] = ..., pixel: _Optional[_Union[Pixel, _Mapping]] = ..., mask: _Optional[bytes] = ..., max_distance: _Optional[float] = ...) -> None: ...

class Pixel(_message.Message):
    __slots__ = ("u", "v")
    U_FIELD_NUMBER: _ClassVar[int]
    V_FIELD_NUMBER: _ClassVar[int]
    u: int
    v: int
    def __init__(self, u: _Optional[int] = ..., v: _Optional[int] = ...) -> None: ...

class PlanRequest(_message.Message):
    __slots__ = ("cloud", "options", "target")
    CLOUD_FIELD_NUMBER: _ClassVar[int]
    OPTIONS_FIELD_NUMBER: _ClassVar[int]
    TARGET_FIELD_NUMBER: _ClassVar[int]
    cloud: PointCloud
    options: PlanOptions
    target: Target
    def __init__(self, cloud: _Optional[_Union[PointCloud, _Mapping]] = ..., options: _Optional[_Union[PlanOptions, _Mapping]] = ..., target: _Optional[_Union[Target, _Mapping]] = ...) -> None: ...

class OrientedBox(_message.Message):
    __slots__ = ("center", "orientation", "rotation", "extent")
    CENTER_FIELD_NUMBER: _ClassVar[int]
    ORIENTATION_FIELD_NUMBER: _ClassVar[int]
    ROTATION_FIELD_NUMBER: _ClassVar[int]
    EXTENT_FIELD_NUMBER: _ClassVar[int]
    center: Vec3
    orientation: Quaternion
    rotation: _containers.RepeatedScalarFieldContainer[float]
    extent: Vec3
    def __init__(self, center: _Optional[_Union[Vec3, _Mapping]] = ..., orientation: _Optional[_Union[Quaternion, _Mapping]] = ..., rotation: _Optional[_Iterable[float]] = ..., extent: _Optional[_Union[Vec3, _Mapping]] = ...) -> None: ...

class Relation(_message.Message):
    __slots__ = ("other_id", "kind", "probability")
    OTHER_ID_FIELD_NUMBER: _ClassVar[int]
    KIND_FIELD_NUMBER: _ClassVar[int]
    PROBABILITY_FIELD_NUMBER: _ClassVar[int]
    other_id: int
    kind: str
    probability: float
    def __init__(self, other_id: _Optional[int] = ..., kind: _Optional[str] = ..., probability: _Optional[float] = ...) -> None: ...

class SecurityScore(_message.Message):
    __slots__ = ("relation", "shape", "size", "total")
    RELATION_FIELD_NUMBER: _ClassVar[int]
    SHAPE_FIELD_NUMBER: _ClassVar[int]
    SIZE_FIELD_NUMBER: _ClassVar[int]
    TOTAL_FIELD_NUMBER: _ClassVar[int]
    relation: float
    shape: float
    size: float
    total: float
    def __init__(self, relation: _Optional[float] = ..., shape: _Optional[float] = ..., size: _Optional[float] = ..., total: _Optional[float] = ...) -> None: ...

class SceneObject(_message.Message):
    __slots__ = ("id", "point_count", "centroid", "box", "support_height", "top_height", "shape_class", "shape_confidence", "shape_probabilities", "size_class", "relations", "order_set", "security", "pick_order", "declined", "decline_code")
    class DeclineCode(int, metaclass=_enum_type_wrapper.EnumTypeWrapper):
        __slots__ = ()
        NOT_DECLINED: _ClassVar[SceneObject.DeclineCode]
        WIDER_THAN_OPENING: _ClassVar[SceneObject.DeclineCode]
        BELOW_MIN_P_SUCCESS: _ClassVar[SceneObject.DeclineCode]
        NO_CANDIDATE: _ClassVar[SceneObject.DeclineCode]
        OUT_OF_REACH: _ClassVar[SceneObject.DeclineCode]
    NOT_DECLINED: SceneObject.DeclineCode
    WIDER_THAN_OPENING: SceneObject.DeclineCode
    BELOW_MIN_P_SUCCESS: SceneObject.DeclineCode
    NO_CANDIDATE: SceneObject.DeclineCode
    OUT_OF_REACH: SceneObject.DeclineCode
    class ShapeProbabilitiesEntry(_message.Message):
        __slots__ = ("key", "value")
        KEY_FIELD_NUMBER: _ClassVar[int]
        VALUE_FIELD_NUMBER: _ClassVar[int]
        key: str
        value: float
        def __init__(self, key: _Optional[str] = ..., value: _Optional[float] = ...) -> None: ...
    ID_FIELD_NUMBER: _ClassVar[int]
    POINT_COUNT_FIELD_NUMBER: _ClassVar[int]
    CENTROID_FIELD_NUMBER: _ClassVar[int]
    BOX_FIELD_NUMBER: _ClassVar[int]
    SUPPORT_HEIGHT_FIELD_NUMBER: _ClassVar[int]
    TOP_HEIGHT_FIELD_NUMBER: _ClassVar[int]
    SHAPE_CLASS_FIELD_NUMBER: _ClassVar[int]
    SHAPE_CONFIDENCE_FIELD_NUMBER: _ClassVar[int]
    SHAPE_PROBABILITIES_FIELD_NUMBER: _ClassVar[int]
    SIZE_CLASS_FIELD_NUMBER: _ClassVar[int]
    RELATIONS_FIELD_NUMBER: _ClassVar[int]
    ORDER_SET_FIELD_NUMBER: _ClassVar[int]
    SECURITY_FIELD_NUMBER: _ClassVar[int]
    PICK_ORDER_FIELD_NUMBER: _ClassVar[int]
    DECLINED_FIELD_NUMBER: _ClassVar[int]
    DECLINE_CODE_FIELD_NUMBER: _ClassVar[int]
    id: int
    point_count: int
    centroid: Vec3
    box: OrientedBox
    support_height: float
    top_height: float
    shape_class: str
    shape_confidence: float
    shape_probabilities: _containers.ScalarMap[str, float]
    size_class: str
    relations: _containers.RepeatedCompositeFieldContainer[Relation]
    order_set: str
    security: SecurityScore
    pick_order: int
    declined: str
    decline_code: SceneObject.DeclineCode
    def __init__(self, id: _Optional[int] = ..., point_count: _Optional[int] = ..., centroid: _Optional[_Union[Vec3, _Mapping]] = ..., box: _Optional[_Union[OrientedBox, _Mapping]] = ..., support_height: _Optional[float] = ..., top_height: _Optional[float] = ..., shape_class: _Optional[str] = ..., shape_confidence: _Optional[float] = ..., shape_probabilities: _Optional[_Mapping[str, float]] = ..., size_class: _Optional[str] = ..., relations: _Optional[_Iterable[_Union[Relation, _Mapping]]] = ..., order_set: _Optional[str] = ..., security: _Optional[_Union[SecurityScore, _Mapping]] = ..., pick_order: _Optional[int] = ..., declined: _Optional[str] = ..., decline_code: _Optional[_Union[SceneObject.DeclineCode, str]] = ...) -> None: ...

class Plane(_message.Message):
    __slots__ = ("a", "b", "c", "d")
    A_FIELD_NUMBER: _ClassVar[int]
    B_FIELD_NUMBER: _ClassVar[int]
    C_FIELD_NUMBER: _ClassVar[int]
    D_FIELD_NUMBER: _ClassVar[int]
    a: float
    b: float
    c: float
    d: float
    def __init__(self, a: _Optional[float] = ..., b: _Optional[float] = ..., c: _Optional[float] = ..., d: _Optional[float] = ...) -> None: ...

class Grasp(_message.Message):
    __slots__ = ("position", "orientation", "rotation", "approach", "closing", "width", "depth", "score", "p_success", "quality_class", "mu_min", "metrics", "object_id", "contacts", "pick", "learned_class", "class_probabilities")
    class MetricsEntry(_message.Message):
        __slots__ = ("key", "value")
        KEY_FIELD_NUMBER: _ClassVar[int]
        VALUE_FIELD_NUMBER: _ClassVar[int]
        key: str
        value: float
        def __init__(self, key: _Optional[str] = ..., value: _Optional[float] = ...) -> None: ...
    POSITION_FIELD_NUMBER: _ClassVar[int]
    ORIENTATION_FIELD_NUMBER: _ClassVar[int]
    ROTATION_FIELD_NUMBER: _ClassVar[int]
    APPROACH_FIELD_NUMBER: _ClassVar[int]
    CLOSING_FIELD_NUMBER: _ClassVar[int]
    WIDTH_FIELD_NUMBER: _ClassVar[int]
    DEPTH_FIELD_NUMBER: _ClassVar[int]
    SCORE_FIELD_NUMBER: _ClassVar[int]
    P_SUCCESS_FIELD_NUMBER: _ClassVar[int]
    QUALITY_CLASS_FIELD_NUMBER: _ClassVar[int]
    MU_MIN_FIELD_NUMBER: _ClassVar[int]
    METRICS_FIELD_NUMBER: _ClassVar[int]
    OBJECT_ID_FIELD_NUMBER: _ClassVar[int]
    CONTACTS_FIELD_NUMBER: _ClassVar[int]
    PICK_FIELD_NUMBER: _ClassVar[int]
    LEARNED_CLASS_FIELD_NUMBER: _ClassVar[int]
    CLASS_PROBABILITIES_FIELD_NUMBER: _ClassVar[int]
    position: Vec3
    orientation: Quaternion
    rotation: _containers.RepeatedScalarFieldContainer[float]
    approach: Vec3
    closing: Vec3
    width: float
    depth: float
    score: float
    p_success: float
    quality_class: int
    mu_min: float
    metrics: _containers.ScalarMap[str, float]
    object_id: int
    contacts: _containers.RepeatedCompositeFieldContainer[Vec3]
    pick: int
    learned_class: int
    class_probabilities: _containers.RepeatedScalarFieldContainer[float]
    def __init__(self, position: _Optional[_Union[Vec3, _Mapping]] = ..., orientation: _Optional[_Union[Quaternion, _Mapping]] = ..., rotation: _Optional[_Iterable[float]] = ..., approach: _Optional[_Union[Vec3, _Mapping]] = ..., closing: _Optional[_Union[Vec3, _Mapping]] = ..., width: _Optional[float] = ..., depth: _Optional[float] = ..., score: _Optional[float] = ..., p_success: _Optional[float] = ..., quality_class: _Optional[int] = ..., mu_min: _Optional[float] = ..., metrics: _Optional[_Mapping[str, float]] = ..., object_id: _Optional[int] = ..., contacts: _Optional[_Iterable[_Union[Vec3, _Mapping]]] = ..., pick: _Optional[int] = ..., learned_class: _Optional[int] = ..., class_probabilities: _Optional[_Iterable[float]] = ...) -> None: ...

class PlanWarning(_message.Message):
    __slots__ = ("code", "message")
    class Code(int, metaclass=_enum_type_wrapper.EnumTypeWrapper):
        __slots__ = ()
        CODE_UNSPECIFIED: _ClassVar[PlanWarning.Code]
        CLOUD_SPAN_OVER_20M: _ClassVar[PlanWarning.Code]
        MEDIAN_DEPTH_OVER_5M: _ClassVar[PlanWarning.Code]
        NO_SUPPORT_PLANE: _ClassVar[PlanWarning.Code]
        FEW_POINTS_IN_WORKSPACE: _ClassVar[PlanWarning.Code]
        CAMERA_BELOW_TABLE: _ClassVar[PlanWarning.Code]
        ONLY_SMALL_SEGMENTS: _ClassVar[PlanWarning.Code]
    CODE_UNSPECIFIED: PlanWarning.Code
    CLOUD_SPAN_OVER_20M: PlanWarning.Code
    MEDIAN_DEPTH_OVER_5M: PlanWarning.Code
    NO_SUPPORT_PLANE: PlanWarning.Code
    FEW_POINTS_IN_WORKSPACE: PlanWarning.Code
    CAMERA_BELOW_TABLE: PlanWarning.Code
    ONLY_SMALL_SEGMENTS: PlanWarning.Code
    CODE_FIELD_NUMBER: _ClassVar[int]
    MESSAGE_FIELD_NUMBER: _ClassVar[int]
    code: PlanWarning.Code
    message: str
    def __init__(self, code: _Optional[_Union[PlanWarning.Code, str]] = ..., message: _Optional[str] = ...) -> None: ...

class PlanResponse(_message.Message):
    __slots__ = ("frame", "objects", "support_plane", "grasps", "timings_ms", "counts", "versions", "pick_order", "warnings", "target_object_id")
    class TimingsMsEntry(_message.Message):
        __slots__ = ("key", "value")
        KEY_FIELD_NUMBER: _ClassVar[int]
        VALUE_FIELD_NUMBER: _ClassVar[int]
        key: str
        value: float
        def __init__(self, key: _Optional[str] = ..., value: _Optional[float] = ...) -> None: ...
    class CountsEntry(_message.Message):
        __slots__ = ("key", "value")
        KEY_FIELD_NUMBER: _ClassVar[int]
        VALUE_FIELD_NUMBER: _ClassVar[int]
        key: str
        value: int
        def __init__(self, key: _Optional[str] = ..., value: _Optional[int] = ...) -> None: ...
    class VersionsEntry(_message.Message):
        __slots__ = ("key", "value")
        KEY_FIELD_NUMBER: _ClassVar[int]
        VALUE_FIELD_NUMBER: _ClassVar[int]
        key: str
        value: str
        def __init__(self, key: _Optional[str] = ..., value: _Optional[str] = ...) -> None: ...
    FRAME_FIELD_NUMBER: _ClassVar[int]
    OBJECTS_FIELD_NUMBER: _ClassVar[int]
    SUPPORT_PLANE_FIELD_NUMBER: _ClassVar[int]
    GRASPS_FIELD_NUMBER: _ClassVar[int]
    TIMINGS_MS_FIELD_NUMBER: _ClassVar[int]
    COUNTS_FIELD_NUMBER: _ClassVar[int]
    VERSIONS_FIELD_NUMBER: _ClassVar[int]
    PICK_ORDER_FIELD_NUMBER: _ClassVar[int]
    WARNINGS_FIELD_NUMBER: _ClassVar[int]
    TARGET_OBJECT_ID_FIELD_NUMBER: _ClassVar[int]
    frame: str
    objects: _containers.RepeatedCompositeFieldContainer[SceneObject]
    support_plane: Plane
    grasps: _containers.RepeatedCompositeFieldContainer[Grasp]
    timings_ms: _containers.ScalarMap[str, float]
    counts: _containers.ScalarMap[str, int]
    versions: _containers.ScalarMap[str, str]
    pick_order: _containers.RepeatedScalarFieldContainer[int]
    warnings: _containers.RepeatedCompositeFieldContainer[PlanWarning]
    target_object_id: int
    def __init__(self, frame: _Optional[str] = ..., objects: _Optional[_Iterable[_Union[SceneObject, _Mapping]]] = ..., support_plane: _Optional[_Union[Plane, _Mapping]] = ..., grasps: _Optional[_Iterable[_Union[Grasp, _Mapping]]] = ..., timings_ms: _Optional[_Mapping[str, float]] = ..., counts: _Optional[_Mapping[str, int]] = ..., versions: _Optional[_Mapping[str, str]] = ..., pick_order: _Optional[_Iterable[int]] = ..., warnings: _Optional[_Iterable[_Union[PlanWarning, _Mapping]]] = ..., target_object_id: _Optional[int] = ...) -> None: ...
