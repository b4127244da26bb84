/* The one header bindgen reads: the whole public API of MuJoCo 2.2.2. */
#include <mujoco/mujoco.h>
