# tf2_msgs/msg/TFMessage only, as geometry2's tf2_msgs (jazzy) defines it: /tf for a venv without ROS.
# On a robot PC tf2_msgs comes from ROS; scripts/env.sh builds this one with colcon from the PyPI wheels.
cmake_minimum_required(VERSION 3.5)
project(tf2_msgs)

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(builtin_interfaces REQUIRED)
find_package(geometry_msgs REQUIRED)

# The wheels' exported *__rosidl_generator_py targets name the include folders of the machine that built
# them (/opt/python/cp311-cp311/...): point them at this Python's and NumPy's (WALKASSIST_PYTHON_INCLUDE,
# WALKASSIST_NUMPY_INCLUDE, given by scripts/env.sh), without touching the installed files.
if(DEFINED WALKASSIST_PYTHON_INCLUDE AND DEFINED WALKASSIST_NUMPY_INCLUDE)
  get_property(_imported DIRECTORY PROPERTY IMPORTED_TARGETS)
  foreach(_target IN LISTS _imported)
    if(_target MATCHES "__rosidl_generator_py$")
      get_target_property(_dirs ${_target} INTERFACE_INCLUDE_DIRECTORIES)
      if(_dirs)
        set(_fixed "")
        foreach(_dir IN LISTS _dirs)
          if(_dir MATCHES "/numpy/")
            list(APPEND _fixed "${WALKASSIST_NUMPY_INCLUDE}")
          elseif(NOT EXISTS "${_dir}" AND _dir MATCHES "/include/python3")
            list(APPEND _fixed "${WALKASSIST_PYTHON_INCLUDE}")
          else()
            list(APPEND _fixed "${_dir}")
          endif()
        endforeach()
        set_target_properties(${_target} PROPERTIES INTERFACE_INCLUDE_DIRECTORIES "${_fixed}")
      endif()
    endif()
  endforeach()
endif()

rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/TFMessage.msg"
  DEPENDENCIES builtin_interfaces geometry_msgs
)

ament_package()
