# Install rules, man pages and the Debian package (./dev package).
#
#   cmake --install build --prefix P    P/bin/posecast-{server,client,loadtest}
#                                       P/share/posecast/{scenes,web}/   (what server/shared_data.h finds)
#                                       P/share/man/man1/posecast-*.1.gz
#   cpack (in build/, -G DEB)           the same under /usr, plus the service component:
#                                       /etc/posecast/scene.json (conffile), /lib/systemd/system/posecast.service
#
# The service component has absolute destinations and is EXCLUDE_FROM_ALL, so
# a plain `cmake --install` never writes to /etc; only the package holds it.
include(GNUInstallDirs)
set(POSECAST_PACKAGE_MAINTAINER "posecast maintainers <posecast@example.org>" CACHE STRING
    "The Debian package's Maintainer field")
set(POSECAST_SHARE_DIR ${CMAKE_INSTALL_DATADIR}/posecast)

set(posecast_programs posecast-server posecast-client)
if(TARGET posecast-loadtest)
  list(APPEND posecast_programs posecast-loadtest)
endif()
install(TARGETS ${posecast_programs} RUNTIME DESTINATION ${CMAKE_INSTALL_BINDIR} COMPONENT posecast)

# Shared files, by glob at install time: the viewer (web/) is being written,
# and these rules take whatever of it exists when installing. Tests, benchmarks
# and the browser test harness stay out; of node_modules only three.js's
# build and its example modules (what the viewer imports), with its license.
install(DIRECTORY ${PROJECT_SOURCE_DIR}/scenes/ DESTINATION ${POSECAST_SHARE_DIR}/scenes COMPONENT posecast
        FILES_MATCHING PATTERN "*.json")
install(DIRECTORY ${PROJECT_SOURCE_DIR}/web/ DESTINATION ${POSECAST_SHARE_DIR}/web COMPONENT posecast
        FILES_MATCHING PATTERN "*.js" PATTERN "*.mjs" PATTERN "*.html" PATTERN "*.css"
        PATTERN "test" EXCLUDE PATTERN "bench" EXCLUDE PATTERN "browser-test" EXCLUDE PATTERN "node_modules" EXCLUDE)
install(CODE "set(POSECAST_THREE_DIR \"${PROJECT_SOURCE_DIR}/web/node_modules/three\")
  set(POSECAST_THREE_DEST \"${POSECAST_SHARE_DIR}/web/node_modules/three\")" COMPONENT posecast)
install(SCRIPT ${CMAKE_CURRENT_SOURCE_DIR}/install_three.cmake COMPONENT posecast)

# Man pages from each binary's --help and --version (help2man), so they cannot
# drift from the options; packaging/man/*.h2m add what --help does not say
# (exit status, files, signals). Not for sanitizer builds, which nobody installs.
find_program(GZIP gzip)
set(POSECAST_MAN_PAGES_DEFAULT ON)
if(POSECAST_SANITIZE OR POSECAST_TSAN OR POSECAST_FUZZ)
  set(POSECAST_MAN_PAGES_DEFAULT OFF)
endif()
option(POSECAST_MAN_PAGES "Generate man pages with help2man" ${POSECAST_MAN_PAGES_DEFAULT})
if(POSECAST_MAN_PAGES)
  find_program(HELP2MAN help2man)
  if(NOT HELP2MAN OR NOT GZIP)
    message(WARNING "help2man or gzip not found: no man pages (./dev setup installs help2man)")
    set(POSECAST_MAN_PAGES OFF)
  endif()
endif()
set(POSECAST_MAN_PAGES ${POSECAST_MAN_PAGES} PARENT_SCOPE)
if(POSECAST_MAN_PAGES)
  set(man_summary_posecast-server "stream skeletal-animation poses to remote clients")
  set(man_summary_posecast-client "make, inspect, sample, watch and verify posecast avatars and streams")
  set(man_summary_posecast-loadtest "measure the tick throughput and fan-out of posecast-server")
  set(man_pages)
  foreach(program ${posecast_programs})
    set(page ${CMAKE_CURRENT_BINARY_DIR}/man/${program}.1)
    add_custom_command(OUTPUT ${page}.gz
      COMMAND ${CMAKE_COMMAND} -E make_directory ${CMAKE_CURRENT_BINARY_DIR}/man
      COMMAND ${HELP2MAN} --no-info --no-discard-stderr --name=${man_summary_${program}}
              --include=${CMAKE_CURRENT_SOURCE_DIR}/man/${program}.h2m --output=${page} $<TARGET_FILE:${program}>
      # -n: no name or time stamp in the gzip header, so the page is reproducible.
      COMMAND ${GZIP} -9nf ${page}
      DEPENDS ${program} ${CMAKE_CURRENT_SOURCE_DIR}/man/${program}.h2m
      COMMENT "Man page ${program}.1"
      VERBATIM)
    list(APPEND man_pages ${page}.gz)
  endforeach()
  add_custom_target(posecast_man_pages ALL DEPENDS ${man_pages})
  install(FILES ${man_pages} DESTINATION ${CMAKE_INSTALL_MANDIR}/man1 COMPONENT posecast)
endif()

install(FILES ${CMAKE_CURRENT_SOURCE_DIR}/copyright DESTINATION ${CMAKE_INSTALL_DOCDIR} COMPONENT posecast)
# Debian wants a changelog in every package (a native one: the version has no
# Debian revision). One entry for the version; the history is git's.
if(GZIP)
  string(TIMESTAMP changelog_date "%a, %d %b %Y %H:%M:%S +0000" UTC)  # honours SOURCE_DATE_EPOCH
  file(WRITE ${CMAKE_CURRENT_BINARY_DIR}/changelog "posecast (${PROJECT_VERSION}) unstable; urgency=medium

  * posecast ${PROJECT_VERSION}; the changes are in the project's git history.

 -- ${POSECAST_PACKAGE_MAINTAINER}  ${changelog_date}
")
  add_custom_command(OUTPUT ${CMAKE_CURRENT_BINARY_DIR}/changelog.gz
    COMMAND ${GZIP} -9nc ${CMAKE_CURRENT_BINARY_DIR}/changelog > ${CMAKE_CURRENT_BINARY_DIR}/changelog.gz
    DEPENDS ${CMAKE_CURRENT_BINARY_DIR}/changelog)
  add_custom_target(posecast_changelog ALL DEPENDS ${CMAKE_CURRENT_BINARY_DIR}/changelog.gz)
  install(FILES ${CMAKE_CURRENT_BINARY_DIR}/changelog.gz DESTINATION ${CMAKE_INSTALL_DOCDIR} COMPONENT posecast)
endif()

# The service: only in the package.
install(FILES ${PROJECT_SOURCE_DIR}/scenes/demo.json DESTINATION /etc/posecast RENAME scene.json
        COMPONENT service EXCLUDE_FROM_ALL)
install(FILES ${CMAKE_CURRENT_SOURCE_DIR}/posecast.service DESTINATION /lib/systemd/system
        COMPONENT service EXCLUDE_FROM_ALL)

# The Debian package: one .deb of both components, dependencies from
# dpkg-shlibdeps; adduser is the one a maintainer script (postinst) needs.
set(CPACK_GENERATOR DEB)
set(CPACK_PACKAGE_NAME posecast)
set(CPACK_PACKAGE_VERSION ${PROJECT_VERSION})
set(CPACK_PACKAGE_CONTACT "${POSECAST_PACKAGE_MAINTAINER}")
set(CPACK_PACKAGE_DESCRIPTION_SUMMARY "skeletal-animation pose server")
# The extended description (dpkg shows the summary as its first line).
set(CPACK_DEBIAN_PACKAGE_DESCRIPTION "posecast plays skeletal animation from glTF 2.0 at a fixed tick and streams
the poses to remote clients. This package holds posecast-server, run as the
sandboxed systemd service posecast.service on 127.0.0.1:7400 with the demo
scene in /etc/posecast/scene.json, the reference client posecast-client, the
load test posecast-loadtest, example scenes and the browser viewer.")
# Installed with DESTDIR set, so the absolute destinations (/etc, /lib) land in
# the package's root, not on the building machine; the prefix is then /usr.
set(CPACK_SET_DESTDIR ON)
set(CPACK_INSTALL_PREFIX /usr)
set(CPACK_PACKAGING_INSTALL_PREFIX /usr)
set(CPACK_DEB_COMPONENT_INSTALL ON)
set(CPACK_COMPONENTS_GROUPING ALL_COMPONENTS_IN_ONE)
set(CPACK_COMPONENTS_ALL posecast service)
set(CPACK_DEBIAN_FILE_NAME DEB-DEFAULT)
set(CPACK_DEBIAN_PACKAGE_SHLIBDEPS ON)
set(CPACK_DEBIAN_PACKAGE_DEPENDS "adduser")
set(CPACK_DEBIAN_PACKAGE_SECTION net)
set(CPACK_DEBIAN_PACKAGE_PRIORITY optional)
set(CPACK_DEBIAN_PACKAGE_CONTROL_EXTRA ${CMAKE_CURRENT_SOURCE_DIR}/debian/postinst ${CMAKE_CURRENT_SOURCE_DIR}/debian/prerm
    ${CMAKE_CURRENT_SOURCE_DIR}/debian/postrm ${CMAKE_CURRENT_SOURCE_DIR}/debian/conffiles)
set(CPACK_DEBIAN_PACKAGE_CONTROL_STRICT_PERMISSION ON)
set(CPACK_STRIP_FILES ON)
include(CPack)
