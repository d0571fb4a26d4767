# Environment for running mbabench on a CPU machine; sourced by the Makefile targets.
export MUJOCO_GL="${MUJOCO_GL:-egl}"
# SAPIEN on CPU needs the newer lavapipe unpacked by scripts/install-vulkan.sh (docs/platform.md#sapien-on-cpu).
_mbabench_icd="${MBABENCH_VULKAN_DIR:-$HOME/.cache/mbabench-vulkan}/lvp_icd_local.json"
if [ -z "${VK_ICD_FILENAMES:-}" ] && [ -f "$_mbabench_icd" ] && ! command -v nvidia-smi >/dev/null 2>&1; then
  export VK_ICD_FILENAMES="$_mbabench_icd"
fi
unset _mbabench_icd
export RAY_AUTH_MODE="${RAY_AUTH_MODE:-disabled}"
