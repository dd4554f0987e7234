"""The scene: models generated from RobotParams (arm, stand, camera, opponent) and their placement.

`python -m shunjun_drake.scene` rewrites the generated files under models/.
"""

from shunjun_drake.scene.arm import (  # noqa: F401
    ARM_BODIES,
    ARM_MODEL_NAME,
    CALIBRATION_MARKER,
    MARKER_RADIUS_M,
    SHINAI_FRICTION,
    SHINAI_OTHER,
    SHINAI_VALID,
    arm_sdf,
)
from shunjun_drake.scene.family import (  # noqa: F401
    DO_LENGTH_RANGE_M,
    DO_RADIUS_RANGE_M,
    GUARDS,
    KIND_SHAPES,
    KOTE_LENGTH_RANGE_M,
    KOTE_RADIUS_RANGE_M,
    MEN_RADIUS_RANGE_M,
    PLATE_RADIUS_RANGE_M,
    OpponentSpec,
    TargetSpec,
    opponent_member,
)
from shunjun_drake.scene.fixtures import camera_parts, stand_parts  # noqa: F401
from shunjun_drake.scene.models import (  # noqa: F401
    generated_models,
    model_file,
    opponent_file,
    static_model_sdf,
    write_generated_models,
)
from shunjun_drake.scene.opponent import (  # noqa: F401
    DO_LENGTH_M,
    DO_RADIUS_M,
    KOTE_LENGTH_M,
    KOTE_RADIUS_M,
    MEN_RADIUS_M,
    OPPONENT_MODEL_NAME,
    OPPONENT_OBSTACLES,
    TARGET_FRICTION,
    TARGET_RGBA,
    OpponentPlacement,
    opponent_parts,
    opponent_target_centres_O,
)
from shunjun_drake.scene.parts import (  # noqa: F401
    ALUMINIUM,
    GREY,
    MARKER_GREEN,
    MDF,
    SERVO_BLACK,
    SHINAI_WHITE,
    Part,
    link_sdf,
)
from shunjun_drake.scene.placement import (  # noqa: F401
    P_W_SHOULDER,
    R_WA,
    SEED_R_CA,
    SEED_SCALE,
    SEED_SR,
    SEED_T_C,
    X_WA,
    CameraPose,
    SceneModels,
    add_scene,
    arm_joint_indices,
    factor_scaled_rotation,
    seed_X_AC,
    target_centre_A,
)
from shunjun_drake.scene.profile import (  # noqa: F401
    ObstacleBox,
    OpponentProfile,
    TargetProfile,
    load_profile,
    save_profile,
)
