#include "sim/internal/scene.h"

#include "absl/strings/str_cat.h"

namespace reds {
namespace {

// Everything but the task object. %OBJECT% is replaced by the object's bodies.
constexpr char kHeader[] = R"(<mujoco model="reds_sim">
  <compiler autolimits="true" angle="radian"/>
  <option timestep="0.002"/>
  <size nconmax="200" njmax="600"/>
  <visual>
    <global offwidth="256" offheight="256" fovy="45"/>
    <quality shadowsize="1024" offsamples="0"/>
    <headlight ambient="0.35 0.35 0.35" diffuse="0.45 0.45 0.45" specular="0.05 0.05 0.05"/>
    <map znear="0.02" zfar="10"/>
  </visual>
  <asset>
    <texture name="sky" type="skybox" builtin="gradient" rgb1="0.62 0.7 0.82" rgb2="0.2 0.22 0.28" width="32" height="32"/>
    <texture name="floor" type="2d" builtin="checker" rgb1="0.33 0.33 0.36" rgb2="0.27 0.27 0.3" width="64" height="64"/>
    <material name="floor" texture="floor" texrepeat="6 6"/>
    <material name="table" rgba="0.78 0.68 0.52 1" specular="0.1"/>
    <material name="wood" rgba="0.52 0.33 0.18 1" specular="0.1"/>
    <material name="lightwood" rgba="0.8 0.62 0.4 1" specular="0.1"/>
    <material name="frame" rgba="0.9 0.9 0.88 1" specular="0.2"/>
    <material name="glass" rgba="0.55 0.78 0.95 0.55" specular="0.6"/>
    <material name="metal" rgba="0.72 0.74 0.78 1" specular="0.7" shininess="0.6"/>
    <material name="dark" rgba="0.2 0.2 0.23 1" specular="0.3"/>
    <material name="finger" rgba="0.85 0.45 0.1 1" specular="0.3"/>
  </asset>
  <default>
    <default class="furniture">
      <geom contype="2" conaffinity="1" material="wood" friction="0.8 0.005 0.0001"/>
    </default>
    <default class="visual">
      <geom contype="0" conaffinity="0" density="100"/>
    </default>
  </default>
  <worldbody>
    <light name="key" pos="0.4 -0.5 1.4" dir="-0.25 0.35 -1" diffuse="0.6 0.6 0.6" specular="0.2 0.2 0.2" castshadow="true"/>
    <geom name="floor" type="plane" pos="0 0 -0.7" size="3 3 0.1" material="floor" contype="0" conaffinity="0"/>
    <geom name="table" type="box" pos="0 0.1 -0.025" size="0.5 0.35 0.025" material="table" contype="2" conaffinity="1" friction="0.6 0.005 0.0001"/>
    <geom name="leg0" class="visual" type="box" pos="-0.45 -0.2 -0.36" size="0.025 0.025 0.34" material="dark"/>
    <geom name="leg1" class="visual" type="box" pos="0.45 -0.2 -0.36" size="0.025 0.025 0.34" material="dark"/>
    <geom name="leg2" class="visual" type="box" pos="-0.45 0.4 -0.36" size="0.025 0.025 0.34" material="dark"/>
    <geom name="leg3" class="visual" type="box" pos="0.45 0.4 -0.36" size="0.025 0.025 0.34" material="dark"/>
    <body name="hand" pos="0 0 0">
      <joint name="hand_x" type="slide" axis="1 0 0" range="-0.4 0.4" damping="60" armature="0.1"/>
      <joint name="hand_y" type="slide" axis="0 1 0" range="-0.3 0.42" damping="60" armature="0.1"/>
      <joint name="hand_z" type="slide" axis="0 0 1" range="0.028 0.35" damping="60" armature="0.1"/>
      <inertial pos="0 0 0.05" mass="0.2" diaginertia="0.001 0.001 0.001"/>
      <geom name="palm" class="visual" type="box" size="0.022 0.012 0.008" pos="0 0 0.034" material="dark"/>
      <geom name="wrist" class="visual" type="cylinder" size="0.014 0.05" pos="0 0 0.14" material="metal"/>
      <geom name="bracket" class="visual" type="box" size="0.01 0.025 0.03" pos="0 -0.03 0.07" material="dark"/>
      <camera name="wrist" pos="0 -0.045 0.075" xyaxes="1 0 0 0 0.71 0.7" fovy="80"/>
      <site name="tcp" type="sphere" size="0.004" rgba="1 1 1 0" group="4"/>
      <body name="finger_left">
        <joint name="finger_left" type="slide" axis="-1 0 0" range="0 0.04" damping="6" armature="0.01"/>
        <geom name="finger_left" type="box" size="0.005 0.01 0.025" pos="-0.006 0 0" material="finger" contype="1" conaffinity="1" condim="4" friction="1.5 0.02 0.001" mass="0.02"/>
      </body>
      <body name="finger_right">
        <joint name="finger_right" type="slide" axis="1 0 0" range="0 0.04" damping="6" armature="0.01"/>
        <geom name="finger_right" type="box" size="0.005 0.01 0.025" pos="0.006 0 0" material="finger" contype="1" conaffinity="1" condim="4" friction="1.5 0.02 0.001" mass="0.02"/>
      </body>
    </body>
    <body name="target" mocap="true" pos="0 0 -0.5">
      <geom name="target" class="visual" type="sphere" size="0.014" rgba="0.1 0.85 0.2 0.85"/>
    </body>
    <body name="distractor0" mocap="true" pos="0 0 -1">
      <geom name="distractor0" class="visual" type="sphere" size="0.025" pos="0 0 0.025" rgba="0.95 0.6 0.1 1"/>
    </body>
    <body name="distractor1" mocap="true" pos="0 0 -1">
      <geom name="distractor1" class="visual" type="cylinder" size="0.02 0.03" pos="0 0 0.03" rgba="0.55 0.25 0.75 1"/>
    </body>
    <body name="distractor2" mocap="true" pos="0 0 -1">
      <geom name="distractor2" class="visual" type="box" size="0.022 0.022 0.022" pos="0 0 0.022" rgba="0.1 0.7 0.75 1"/>
    </body>
)";

constexpr char kFooter[] = R"(  </worldbody>
  <contact>
    <exclude body1="finger_left" body2="finger_right"/>
  </contact>
  <actuator>
    <position name="hand_x" joint="hand_x" kp="3000" ctrlrange="-0.4 0.4"/>
    <position name="hand_y" joint="hand_y" kp="3000" ctrlrange="-0.3 0.42"/>
    <position name="hand_z" joint="hand_z" kp="3000" ctrlrange="0.028 0.35"/>
    <position name="finger_left" joint="finger_left" kp="600" ctrlrange="0 0.04"/>
    <position name="finger_right" joint="finger_right" kp="600" ctrlrange="0 0.04"/>
  </actuator>
</mujoco>
)";

// A cabinet whose drawer slides out towards -y (towards the camera).
constexpr char kDrawer[] = R"(    <body name="drawer_base" mocap="true" pos="0 0.2 0">
      <geom class="furniture" type="box" size="0.1 0.1 0.005" pos="0 0 0.005"/>
      <geom class="furniture" type="box" size="0.1 0.1 0.005" pos="0 0 0.115"/>
      <geom class="furniture" type="box" size="0.005 0.1 0.06" pos="-0.095 0 0.06"/>
      <geom class="furniture" type="box" size="0.005 0.1 0.06" pos="0.095 0 0.06"/>
      <geom class="furniture" type="box" size="0.1 0.005 0.06" pos="0 0.095 0.06"/>
      <body name="drawer" pos="0 0 0.06">
        <joint name="drawer" type="slide" axis="0 -1 0" range="0 0.16" damping="8"/>
        <geom name="drawer_box" class="furniture" type="box" size="0.085 0.09 0.04" pos="0 -0.005 0" material="lightwood" mass="0.4"/>
        <geom name="drawer_front" class="furniture" type="box" size="0.09 0.005 0.05" pos="0 -0.1 0" material="lightwood" mass="0.1"/>
        <geom name="drawer_bar" class="furniture" type="capsule" fromto="-0.035 -0.15 0 0.035 -0.15 0" size="0.007" material="metal" mass="0.02"/>
        <geom class="furniture" type="box" size="0.005 0.0225 0.005" pos="-0.035 -0.1275 0" material="metal" mass="0.01"/>
        <geom class="furniture" type="box" size="0.005 0.0225 0.005" pos="0.035 -0.1275 0" material="metal" mass="0.01"/>
        <site name="drawer_hook" type="sphere" size="0.005" pos="0 -0.124 0" rgba="1 1 1 0" group="4"/>
      </body>
    </body>
)";

// A door hinged at the base origin about -z; it opens towards -y.
constexpr char kDoor[] = R"(    <body name="door_base" mocap="true" pos="-0.1 0.2 0">
      <geom class="furniture" type="cylinder" size="0.012 0.105" pos="0 0 0.105" material="metal"/>
      <geom class="furniture" type="box" size="0.08 0.012 0.105" pos="-0.092 0 0.105" material="wood"/>
      <geom class="furniture" type="box" size="0.03 0.03 0.004" pos="0 0 0.004" material="dark"/>
      <body name="door" pos="0 0 0">
        <joint name="door" type="hinge" axis="0 0 -1" pos="0 0 0" range="0 1.6" damping="0.05" frictionloss="0.01"/>
        <geom name="door_panel" class="furniture" type="box" size="0.085 0.008 0.09" pos="0.1 0 0.1" material="lightwood" mass="0.5"/>
        <geom name="door_bar" class="furniture" type="capsule" fromto="0.16 -0.055 0.06 0.16 -0.055 0.165" size="0.007" material="metal" mass="0.02"/>
        <geom class="furniture" type="box" size="0.005 0.0235 0.005" pos="0.16 -0.0315 0.06" material="metal" mass="0.01"/>
        <site name="door_handle" type="sphere" size="0.005" pos="0.16 -0.055 0.11" rgba="1 1 1 0" group="4"/>
      </body>
    </body>
)";

// A window frame whose sash slides along x (closed at the right, x >= 0).
constexpr char kWindow[] = R"(    <body name="window_base" mocap="true" pos="0 0.25 0">
      <geom class="furniture" type="box" size="0.213 0.025 0.006" pos="0 0 0.006" material="frame"/>
      <geom class="furniture" type="box" size="0.213 0.025 0.006" pos="0 0 0.21" material="frame"/>
      <geom class="furniture" type="box" size="0.008 0.025 0.1" pos="-0.205 0 0.108" material="frame"/>
      <geom class="furniture" type="box" size="0.008 0.025 0.1" pos="0.205 0 0.108" material="frame"/>
      <geom class="visual" type="box" size="0.097 0.003 0.098" pos="-0.1 0.012 0.108" material="glass"/>
      <body name="window" pos="0 0 0">
        <joint name="window" type="slide" axis="1 0 0" range="-0.19 0" damping="10"/>
        <geom name="window_glass" class="furniture" type="box" size="0.095 0.005 0.095" pos="0.1 -0.006 0.108" material="glass" mass="0.3"/>
        <geom class="visual" type="box" size="0.097 0.007 0.006" pos="0.1 -0.006 0.2" material="frame"/>
        <geom class="visual" type="box" size="0.097 0.007 0.006" pos="0.1 -0.006 0.016" material="frame"/>
        <geom class="visual" type="box" size="0.006 0.007 0.098" pos="0.003 -0.006 0.108" material="frame"/>
        <geom class="visual" type="box" size="0.006 0.007 0.098" pos="0.197 -0.006 0.108" material="frame"/>
        <geom name="window_bar" class="furniture" type="capsule" fromto="0.02 -0.042 0.07 0.02 -0.042 0.15" size="0.007" material="metal" mass="0.02"/>
        <geom class="furniture" type="box" size="0.004 0.0155 0.004" pos="0.02 -0.0265 0.07" material="metal" mass="0.01"/>
        <geom class="furniture" type="box" size="0.004 0.0155 0.004" pos="0.02 -0.0265 0.15" material="metal" mass="0.01"/>
        <site name="window_handle" type="sphere" size="0.005" pos="0.02 -0.042 0.11" rgba="1 1 1 0" group="4"/>
      </body>
    </body>
)";

// A spring-loaded push button in a housing.
constexpr char kButton[] = R"(    <body name="button_base" mocap="true" pos="0 0.1 0">
      <geom class="furniture" type="box" size="0.035 0.035 0.025" pos="0 0 0.025" material="dark"/>
      <geom class="visual" type="cylinder" size="0.026 0.001" pos="0 0 0.0505" rgba="0.95 0.85 0.2 1"/>
      <body name="button" pos="0 0 0.05">
        <joint name="button" type="slide" axis="0 0 1" range="-0.02 0" stiffness="400" damping="4"/>
        <geom name="button_cap" class="furniture" type="cylinder" size="0.02 0.01" pos="0 0 0.01" rgba="0.85 0.1 0.1 1" mass="0.02"/>
        <site name="button_top" type="sphere" size="0.005" pos="0 0 0.02" rgba="1 1 1 0" group="4"/>
      </body>
    </body>
)";

// A red cube that can be pushed around.
constexpr char kCube[] = R"(    <body name="cube" pos="0 0 0.02">
      <freejoint name="cube"/>
      <geom name="cube" type="box" size="0.02 0.02 0.02" rgba="0.85 0.12 0.1 1" mass="0.1" friction="0.5 0.005 0.0001" contype="1" conaffinity="1"/>
    </body>
)";

// A green peg and a red box with a square hole.
constexpr char kPeg[] = R"(    <body name="peg" pos="0 0 0.035">
      <freejoint name="peg"/>
      <geom name="peg" type="box" size="0.012 0.012 0.035" rgba="0.15 0.75 0.2 1" mass="0.02" friction="1.0 0.01 0.001" condim="4" contype="1" conaffinity="1"/>
      <site name="peg_grasp" type="sphere" size="0.004" pos="0 0 0.025" rgba="1 1 1 0" group="4"/>
      <site name="peg_bottom" type="sphere" size="0.004" pos="0 0 -0.035" rgba="1 1 1 0" group="4"/>
    </body>
    <body name="hole_base" mocap="true" pos="0.1 0.1 0">
      <geom class="furniture" type="box" size="0.02 0.06 0.025" pos="-0.04 0 0.025" rgba="0.8 0.15 0.12 1"/>
      <geom class="furniture" type="box" size="0.02 0.06 0.025" pos="0.04 0 0.025" rgba="0.8 0.15 0.12 1"/>
      <geom class="furniture" type="box" size="0.02 0.02 0.025" pos="0 -0.04 0.025" rgba="0.8 0.15 0.12 1"/>
      <geom class="furniture" type="box" size="0.02 0.02 0.025" pos="0 0.04 0.025" rgba="0.8 0.15 0.12 1"/>
      <geom class="visual" type="box" size="0.02 0.02 0.001" pos="0 0 0.001" rgba="0.3 0.05 0.05 1"/>
      <site name="hole_center" type="sphere" size="0.004" pos="0 0 0.05" rgba="1 1 1 0" group="4"/>
    </body>
)";

}  // namespace

std::string BuildSceneXml(const std::string& object) {
  const char* body = nullptr;
  if (object == "drawer") body = kDrawer;
  if (object == "door") body = kDoor;
  if (object == "window") body = kWindow;
  if (object == "button") body = kButton;
  if (object == "cube") body = kCube;
  if (object == "peg") body = kPeg;
  if (body == nullptr) return "";
  return absl::StrCat(kHeader, body, kFooter);
}

mjvCamera FrontCamera() {
  mjvCamera cam;
  mjv_defaultCamera(&cam);
  cam.type = mjCAMERA_FREE;
  cam.lookat[0] = 0.02;
  cam.lookat[1] = 0.06;
  cam.lookat[2] = 0.04;
  cam.distance = 0.72;
  cam.azimuth = 90.0;
  cam.elevation = -38.0;
  return cam;
}

}  // namespace reds
