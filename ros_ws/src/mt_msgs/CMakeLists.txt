cmake_minimum_required(VERSION 3.8)
project(mt_msgs)

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(std_msgs REQUIRED)

rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/StateBatch.msg"
  "msg/EffortBatch.msg"
  "msg/Transition.msg"
  "msg/EpisodeSummary.msg"
  "msg/NamedArray.msg"
  "msg/Policy.msg"
  "msg/LearnerProgress.msg"
  "msg/TemplateSpec.msg"
  "msg/TaskTemplates.msg"
  "srv/ResetEnvs.srv"
  DEPENDENCIES std_msgs
)

ament_export_dependencies(rosidl_default_runtime)
ament_package()
