"""Target detection in organized point clouds: crop, HSV classes, region growing, shape fits.

config (DetectorConfig, KindConfig), segmentation (crop, colour classes,
self-removal, region growing), fits (sphere and capped-cylinder fits),
locate (a region's shape and size, Target), detector (detect_targets, the
TargetDetector system), obstacles (the non-target clusters as boxes: find_obstacles),
survey (an opponent's profile from a few frames), kernels and shape_kernels (the numba
loops).
"""

from shunjun_drake.perception.config import (  # noqa: F401
    UP_A,
    DetectorConfig,
    KindConfig,
    load_detector_config,
)
from shunjun_drake.perception.detector import Target, TargetDetector, detect_targets  # noqa: F401
from shunjun_drake.perception.fits import (  # noqa: F401
    axis_circle,
    fit_sphere,
    free_sphere_rms,
    refine_capped_cylinder,
)
from shunjun_drake.perception.obstacles import ObstacleConfig, find_obstacles  # noqa: F401
from shunjun_drake.perception.segmentation import (  # noqa: F401
    check_cloud,
    crop_classify,
    crop_mask,
    grow_regions,
    in_hsv_range,
    rgb_to_hsv,
    robot_capsules_C,
    self_mask,
)
from shunjun_drake.perception.survey import (  # noqa: F401
    obstacle_boxes,
    profile_detector_config,
    survey_opponent,
)
