"""Settings of the perception service, read from `PERCEPTION_*` environment variables.

``backend`` picks the family for every endpoint; ``<endpoint>_backend`` overrides it for one endpoint, so the families
can be mixed (say, Grounded SAM 2 objects with the reference grasp sampler).
"""

from __future__ import annotations

from typing import Literal

from pydantic import Field
from supermimic.settings import ServiceSettings, service_config

from sm_perception.algorithms.grasps import GripperGeometry
from sm_perception.algorithms.table import TabletopParams

# The algorithms' parameter objects hold the defaults (with their units and reasons); a setting only exposes one.
_TABLE, _GRIPPER = TabletopParams(), GripperGeometry()

Family = Literal["reference", "foundation"]
ENDPOINTS = ("hands", "objects", "track", "depth", "grasps")


class Settings(ServiceSettings):
    model_config = service_config("PERCEPTION_")

    port: int = 8003
    backend: Family = "reference"
    hands_backend: Family | None = None
    objects_backend: Family | None = None
    track_backend: Family | None = None
    depth_backend: Family | None = None
    grasps_backend: Family | None = None

    # hands (MediaPipe, both families)
    hands_model_complexity: int = Field(default=1, ge=0, le=1, description="0 is faster, 1 is more accurate")
    hands_min_detection_confidence: float = Field(default=0.5, ge=0.0, le=1.0)
    hands_min_tracking_confidence: float = Field(default=0.5, ge=0.0, le=1.0)

    # objects (reference tabletop segmentation)
    table_distance_m: float = Field(default=_TABLE.table_distance, gt=0,
                                    description="RANSAC inlier distance to the table plane")
    min_height_m: float = Field(default=_TABLE.min_height, gt=0,
                                description="points lower than this above the table are table")
    cluster_eps_m: float = Field(default=_TABLE.eps, gt=0, description="DBSCAN neighbourhood radius (minimum)")
    min_cluster_points: int = Field(default=_TABLE.min_points, ge=1, description="on the stride-subsampled cloud")
    max_object_height_m: float = Field(default=_TABLE.max_height, gt=0,
                                       description="clusters taller than this are not objects")
    robot_base_radius_m: float = Field(default=_TABLE.robot_base_radius, ge=0,
                                       description="clusters this close to the base are the arm")
    cloud_stride: int = Field(default=_TABLE.stride, ge=1, description="pixel stride of the clustered cloud")

    # grasps (reference antipodal sampler)
    gripper_max_opening_m: float = Field(default=_GRIPPER.max_opening, gt=0,
                                         description="xArm gripper's maximum opening")
    min_grasp_points: int = Field(default=50, ge=3, description="fewer valid depth points -> insufficient_points")

    # foundation checkpoints: local folders in Hugging Face layout (save_pretrained), never downloaded
    gdino_path: str | None = Field(default=None, description="GroundingDINO (transformers) folder")
    sam2_path: str | None = Field(default=None, description="SAM2 image model (transformers Sam2Model) folder")
    sam2_video_path: str | None = Field(default=None, description="SAM2 video model (transformers Sam2VideoModel, with "
                                        "its memory weights) folder; defaults to sam2_path")
    depth_path: str | None = Field(default=None, description="Depth Anything V2 (transformers) folder")
    anygrasp_checkpoint: str | None = Field(default=None, description="AnyGrasp checkpoint (licensed, optional)")
    box_threshold: float = Field(default=0.30, ge=0.0, le=1.0, description="GroundingDINO box score threshold")
    text_threshold: float = Field(default=0.25, ge=0.0, le=1.0)
    depth_input_size: int = Field(default=518, ge=14, description="Depth Anything's shorter input side, pixels")
    device: str = Field(default="cpu", description="torch device of the foundation models")

    def family(self, endpoint: str) -> Family:
        """The backend family serving one endpoint: its override, else ``backend``."""
        return getattr(self, f"{endpoint}_backend") or self.backend
