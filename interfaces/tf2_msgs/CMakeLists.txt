# Minimal tf2_msgs: only TFMessage (the /tf and /tf_static type), identical to Jazzy's so the type hash matches.
cmake_minimum_required(VERSION 3.8)
project(tf2_msgs)

find_package(ament_cmake REQUIRED)
find_package(geometry_msgs REQUIRED)
find_package(rosidl_default_generators REQUIRED)

rosidl_generate_interfaces(${PROJECT_NAME} "msg/TFMessage.msg" DEPENDENCIES geometry_msgs)

# The ROS pip wheels' exported *__rosidl_generator_py targets name the Python and NumPy include dirs of the
# machine that built them (/opt/python/...), which CMake rejects as non-existent.  Point such missing dirs at
# the local ones (found above by rosidl_generator_py); a no-op with a regular ROS install.
get_directory_property(_imported IMPORTED_TARGETS)
foreach(_target IN LISTS _imported)
  get_target_property(_dirs ${_target} INTERFACE_INCLUDE_DIRECTORIES)
  if(NOT _dirs)
    continue()
  endif()
  set(_fixed "")
  foreach(_dir IN LISTS _dirs)
    if(NOT EXISTS "${_dir}" AND _dir MATCHES "/include/python3\\.[0-9]+$")
      set(_dir ${Python3_INCLUDE_DIRS})
    elseif(NOT EXISTS "${_dir}" AND _dir MATCHES "/numpy/_core/include$")
      set(_dir ${Python3_NumPy_INCLUDE_DIRS})
    endif()
    list(APPEND _fixed ${_dir})
  endforeach()
  set_target_properties(${_target} PROPERTIES INTERFACE_INCLUDE_DIRECTORIES "${_fixed}")
endforeach()

ament_export_dependencies(rosidl_default_runtime)
ament_package()
