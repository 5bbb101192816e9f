# tf2_msgs reduced to msg/TFMessage.msg (origin: ros2/geometry2, tf2_msgs/CMakeLists.txt, which
# also generates TF2Error, FrameGraph, LookupTransform and the action). Built by
# tools/build_tf2_msgs.sh.
cmake_minimum_required(VERSION 3.5)
project(tf2_msgs)

if(NOT CMAKE_CXX_STANDARD)
  set(CMAKE_CXX_STANDARD 17)
  set(CMAKE_CXX_STANDARD_REQUIRED ON)
endif()

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(builtin_interfaces REQUIRED)
find_package(geometry_msgs REQUIRED)

rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/TFMessage.msg"
  DEPENDENCIES builtin_interfaces geometry_msgs
)

# The message wheels' exported *__rosidl_generator_py targets name the include directories of the
# machine that built them (/opt/python/cp311-cp311/...: Python.h and numpy's headers). Point every
# such directory that does not exist here at this interpreter's (Python3_EXECUTABLE, set by
# tools/build_tf2_msgs.sh) before CMake checks the imported targets at generate time.
find_package(Python3 REQUIRED COMPONENTS Interpreter Development.Module NumPy)
get_property(_imported DIRECTORY PROPERTY IMPORTED_TARGETS)
foreach(_target IN LISTS _imported)
  get_target_property(_dirs ${_target} INTERFACE_INCLUDE_DIRECTORIES)
  if(NOT _dirs)
    continue()
  endif()
  set(_fixed "")
  set(_changed FALSE)
  foreach(_dir IN LISTS _dirs)
    if(NOT _dir MATCHES "^\\$<" AND NOT EXISTS "${_dir}")
      set(_changed TRUE)
      if(_dir MATCHES "numpy/.*include$")
        set(_dir ${Python3_NumPy_INCLUDE_DIRS})
      elseif(_dir MATCHES "include/python3")
        set(_dir ${Python3_INCLUDE_DIRS})
      else()
        message(FATAL_ERROR "${_target}: include directory ${_dir} does not exist")
      endif()
    endif()
    list(APPEND _fixed ${_dir})
  endforeach()
  if(_changed)
    message(STATUS "${_target}: include directories pointed at ${Python3_EXECUTABLE}'s")
    set_target_properties(${_target} PROPERTIES INTERFACE_INCLUDE_DIRECTORIES "${_fixed}")
  endif()
endforeach()

ament_package()
