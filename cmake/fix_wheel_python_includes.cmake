# The ROS 2 PyPI wheels were built in a manylinux container: their exported
# <pkg>::<pkg>__rosidl_generator_py targets carry the include directory
# /opt/python/cp311-cp311/include/python3.11, which does not exist elsewhere, and CMake's
# generate step fails on it. Point those targets at this interpreter's headers instead.
# On a regular ROS 2 install the paths exist and nothing is changed.
find_package(Python3 REQUIRED COMPONENTS Interpreter Development.Module)

macro(s2l_fix_wheel_python_includes)
  foreach(_pkg ${ARGN})
    find_package(${_pkg} REQUIRED)
    set(_target "${_pkg}::${_pkg}__rosidl_generator_py")
    if(TARGET ${_target})
      get_target_property(_dirs ${_target} INTERFACE_INCLUDE_DIRECTORIES)
      set(_fixed "")
      set(_changed FALSE)
      foreach(_dir ${_dirs})
        if(_dir MATCHES "^/opt/python/" AND NOT EXISTS "${_dir}")
          list(APPEND _fixed ${Python3_INCLUDE_DIRS})
          set(_changed TRUE)
        else()
          list(APPEND _fixed "${_dir}")
        endif()
      endforeach()
      if(_changed)
        set_target_properties(${_target} PROPERTIES INTERFACE_INCLUDE_DIRECTORIES "${_fixed}")
      endif()
    endif()
  endforeach()
endmacro()
