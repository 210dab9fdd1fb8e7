# Writes the version header (cmake/version.h.in). Runs at every build, so a new
# HEAD is picked up without reconfiguring; configure_file leaves the header
# untouched when the commit is unchanged, so nothing recompiles then.
# In: SOURCE_DIR, GIT_EXECUTABLE (may be empty), POSECAST_VERSION, TEMPLATE, OUTPUT.
set(POSECAST_GIT_COMMIT unknown)
if(GIT_EXECUTABLE)
  execute_process(COMMAND "${GIT_EXECUTABLE}" -C "${SOURCE_DIR}" rev-parse --short=7 HEAD
                  OUTPUT_VARIABLE commit OUTPUT_STRIP_TRAILING_WHITESPACE ERROR_QUIET RESULT_VARIABLE rc)
  if(rc EQUAL 0 AND commit MATCHES "^[0-9a-f]+$")
    set(POSECAST_GIT_COMMIT "${commit}")
  endif()
endif()
configure_file("${TEMPLATE}" "${OUTPUT}" @ONLY)
