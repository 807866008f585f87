// MJCF scenes of the task suite, written as strings (Debian's MuJoCo 2.2.2 has
// no mjSpec). Every scene holds the table, the mocap-driven gripper, a target
// marker, three distractors (hidden unless the variant is on) and one object:
// "drawer", "door", "window", "button", "cube" or "peg". Thread-safe.
#ifndef REDS_SIM_INTERNAL_SCENE_H_
#define REDS_SIM_INTERNAL_SCENE_H_

#include <string>

#include <mujoco/mujoco.h>

namespace reds {

// Empty string for an unknown object.
std::string BuildSceneXml(const std::string& object);

// The suite's front camera (free, looking at the table), before any
// camera-pose variant.
mjvCamera FrontCamera();

// Geometry shared between the scenes and the task code (metres).
namespace scene {
inline constexpr double kFingerHalfX = 0.005;   // finger box half sizes
inline constexpr double kFingerHalfY = 0.01;
inline constexpr double kFingerHalfZ = 0.025;
inline constexpr double kFingerOpen = 0.04;     // finger joint range [0, kFingerOpen]
inline constexpr double kTableTopZ = 0.0;
inline constexpr double kMinTcpZ = 0.028;       // keeps the fingertips above the table
// Drawer: hook point (between bar and drawer front) in the drawer frame.
inline constexpr double kDrawerHookY = -0.124;
inline constexpr double kDrawerBarInnerY = -0.143;  // bar surface facing the drawer
inline constexpr double kDrawerFrontY = -0.105;     // drawer front face
inline constexpr double kDrawerRange = 0.16;
// Door: hinge at the base origin, axis -z; the handle is a vertical bar
// (site door_handle at its middle) that the fingers pinch.
inline constexpr double kDoorRange = 1.6;
// Window: sash slides along +x, closed at 0, open towards -kWindowRange.
inline constexpr double kWindowRange = 0.19;
inline constexpr double kWindowBarRadius = 0.007;
// Button travel.
inline constexpr double kButtonTravel = 0.02;
// Cube half size; peg half sizes; hole half size.
inline constexpr double kCubeHalf = 0.02;
inline constexpr double kPegHalfXY = 0.012;
inline constexpr double kPegHalfZ = 0.035;
inline constexpr double kHoleHalf = 0.02;
inline constexpr double kHoleDepth = 0.05;
}  // namespace scene

}  // namespace reds

#endif  // REDS_SIM_INTERNAL_SCENE_H_
