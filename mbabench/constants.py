"""Names shared across modules: observation keys, zarr keys, run-folder files. Look them up here."""

# Observation dict keys: the contract between suites and policies, so both sides name them from one place.
POINT_CLOUD = "point_cloud"  # (N, 6) float32: xyz + rgb (0-255), in the suite's point-cloud frame
IMAGE = "image"  # (H, W, 3) uint8 RGB, correctly oriented
DEPTH = "depth"  # (H, W) float32 metric depth of the point-cloud camera
AGENT_POS = "agent_pos"  # (S,) float32 robot state as DP3 defines it per suite
OBJECT_POSE = "object_pose"  # (7,) float32: position xyz + quaternion wxyz, same frame as the point cloud
FULL_STATE = "full_state"  # (D,) float32 the simulator's raw observation (MetaWorld's 39-d), for experts
SIM_STATE = "sim_state"  # (D,) float64 Adroit physics state (qpos, qvel, the reset's randomised model values), for privileged experts; never recorded
IMAGINED_ROBOT = "imagin_robot"  # (96, 7) float32 DexArt imagined hand points (DP3's key name)


# Training-sample keys (produced by mbabench.demos.dataset, consumed by policies).
ACTION = "action"  # (horizon, A)
MBA_SUFFIX = "_mba"  # the +MBA variant of policy `<name>` is `<name>_mba` (built-ins and plug-ins alike)
ACTION_BOUNDS = (-1.0, 1.0)  # every suite's action space is the box [-1, 1]^A (suites/*: gym.spaces.Box(-1, 1))
OBJECT_MOTION = "object_motion"  # (horizon, 9): translation + 6D rotation, aligned with the action window

# Zarr layout, DP3's names (docs/protocol.md#data-layout-and-training-windows): data/<key>, meta/episode_ends.
ZARR_DATA = "data"
ZARR_META = "meta"
ZARR_EPISODE_ENDS = "episode_ends"
# observation key -> zarr key. DP3 calls the RGB image `img` and the robot state `state`.
ZARR_KEY = {
    POINT_CLOUD: "point_cloud",
    IMAGE: "img",
    DEPTH: "depth",
    AGENT_POS: "state",
    OBJECT_POSE: "object_pose",
    FULL_STATE: "full_state",
    IMAGINED_ROBOT: "imagin_robot",
    ACTION: "action",
}

# Version of each suite's observation semantics. Bump when camera, crop, pose frame or body choice
# changes, so that old demos and results are never silently mixed with new ones.
SUITE_VERSION = {"metaworld": 1, "adroit": 1, "dexart": 4}  # dexart 2: floating base range 0.5 -> 1.0 m; 3: forearm along the arm; 4: arm contacts per link, per-point cloud noise

# The seeds a run takes: training (and episode reset) seeds are what numpy and the simulators accept,
# demo seeds 31 bits, as the per-episode demo seeds derived from them (demos.generate.episode_seed).
MAX_SEED = 2**32 - 1
MAX_DEMO_SEED = 2**31 - 1

# How the note under an unexpected training exception starts (mbabench.train); a sweep reading a worker's
# log for the error looks past it (mbabench.sweep.state.last_error_line).
FAILURE_NOTE = "mbabench: training "

# Where every verb writes by default: a folder git ignores (.gitignore), so that a clone's committed
# results/ only ever holds what was committed (a study names its own folder, e.g. results/<study>/).
DEFAULT_OUT = "runs"

# Run folder contents (mbabench.results owns their schemas).
RUN_CONFIG = "config.json"
RUN_PLUGIN = "plugin"  # config.json key: package, version and reference of a plug-in policy (not compared on resume)
RUN_CHECKPOINT = "checkpoint.pt"
RUN_TRAIN_LOG = "train_log.parquet"
RUN_EVALS = "evals.parquet"
RUN_EPISODES = "episodes.parquet"
RUN_RESULT = "result.json"
RUN_MOTION = "motion.parquet"  # MBA policies: predicted vs actual object motion, one row per chunk
RUN_VIDEOS = "videos"  # rollout MP4s: epoch<E>_episode<k>.mp4 (training), eval_episode<k>.mp4 (mbabench eval)
