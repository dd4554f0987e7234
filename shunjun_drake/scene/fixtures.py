"""Our stand (floor, base, shoulder and camera posts) and the DS325 camera body."""

from shunjun_drake.scene.parts import MDF, SERVO_BLACK, Part


def stand_parts() -> list[Part]:
    """Our stand in W: floor, MDF base, shoulder post and servo, camera post."""
    return [
        Part("floor", "box", (1.6, 1.2, 0.01), (0.2, 0, -0.005), rgba=(0.33, 0.36, 0.33, 1),
             mass_kg=0.0),
        Part("base_plate", "box", (0.30, 0.24, 0.012), (-0.04, 0.02, 0.006), rgba=MDF,
             mass_kg=0.95),
        Part("shoulder_post", "box", (0.05, 0.04, 0.27), (0.06, 0.055, 0.147), rgba=MDF,
             mass_kg=0.35),
        Part("shoulder_servo", "box", (0.06, 0.03, 0.045), (0.06, 0.05, 0.30),
             rgba=SERVO_BLACK, mass_kg=0.10),
        Part("camera_post", "box", (0.02, 0.02, 0.43), (-0.132, 0.088, 0.227), rgba=MDF,
             mass_kg=0.15),
        Part("suction_cup", "cylinder", (0.05, 0.03), (-0.04, 0.02, 0.027),
             rgba=(0.2, 0.2, 0.25, 1), mass_kg=0.25),
    ]


def camera_parts() -> list[Part]:
    """The DS325 body in the optical frame C (behind the lens, so it never self-occludes)."""
    return [Part("ds325", "box", (0.105, 0.025, 0.03), (0, 0, -0.016), rgba=(0.15, 0.15, 0.15, 1),
                 mass_kg=0.10)]
