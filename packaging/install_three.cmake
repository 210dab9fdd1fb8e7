# Install-time part of packaging/CMakeLists.txt: the browser viewer's copy of
# three.js, only when web/node_modules/three exists when installing (the viewer
# brings it with npm), so an install without it leaves no empty directories.
# In: POSECAST_THREE_DIR (source), POSECAST_THREE_DEST (relative to the prefix).
if(EXISTS "${POSECAST_THREE_DIR}/build")
  set(dest "${CMAKE_INSTALL_PREFIX}/${POSECAST_THREE_DEST}")
  file(INSTALL DESTINATION "${dest}" TYPE DIRECTORY FILES "${POSECAST_THREE_DIR}/build")
  if(EXISTS "${POSECAST_THREE_DIR}/examples/jsm")
    file(INSTALL DESTINATION "${dest}/examples" TYPE DIRECTORY FILES "${POSECAST_THREE_DIR}/examples/jsm")
  endif()
  # three.js is MIT: its license goes with it.
  file(INSTALL DESTINATION "${dest}" TYPE FILE FILES "${POSECAST_THREE_DIR}/LICENSE" "${POSECAST_THREE_DIR}/package.json")
endif()
