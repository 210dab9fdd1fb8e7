# Test code is compiled for compile time, not speed: ./dev test compiles it
# three times (Release, ASan, TSan), and -O0 took 40-45 % less CPU than the
# build type's level (server_test.cpp: 17.6 s at -O3, 10.6 at -O0; ws_test.cpp
# under ASan: 70 s at -O1, 40 at -O0; measured on the 2-core VM). What the
# tests exercise, the libraries and the apps, keeps the build type's flags;
# so does the support library, whose double-precision reference evaluator
# is the one heavy computation in test code (6 s at -O0 for RandomRigs).
set(POSECAST_TEST_CODE_OPTIONS -O0)

# One executable and one ctest entry per test file (tests mirror the modules).
function(posecast_test name)
  cmake_parse_arguments(T "" "" "SOURCES;LIBS" ${ARGN})
  add_executable(${name} ${T_SOURCES})
  target_compile_options(${name} PRIVATE ${POSECAST_TEST_CODE_OPTIONS})
  target_link_libraries(${name} PRIVATE ${T_LIBS} GTest::gtest GTest::gtest_main)
  target_include_directories(${name} PRIVATE ${PROJECT_SOURCE_DIR})
  target_compile_definitions(${name} PRIVATE
    POSECAST_SHARED_ASSETS="${PROJECT_SOURCE_DIR}/../shared/assets"
    POSECAST_SOURCE_DIR="${PROJECT_SOURCE_DIR}")
  add_test(NAME ${name} COMMAND ${name})
  set_tests_properties(${name} PROPERTIES TIMEOUT 300)
endfunction()

add_library(posecast_test_support STATIC support/reference_eval.cpp support/gltf_fixture.cpp)
# Test support may not depend on proto: the anim tests link it alone.
target_include_directories(posecast_test_support PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(posecast_test_support PUBLIC posecast_anim glm::glm TinyGLTF::TinyGLTF nlohmann_json::nlohmann_json GTest::gtest)

set(ANIM_LIBS posecast_anim posecast_test_support glm::glm)
posecast_test(anim_math_test SOURCES anim/math_test.cpp LIBS ${ANIM_LIBS})
posecast_test(anim_sampling_test SOURCES anim/sampling_test.cpp LIBS ${ANIM_LIBS})
posecast_test(anim_model_palette_test SOURCES anim/model_palette_test.cpp LIBS ${ANIM_LIBS})
posecast_test(anim_blending_test SOURCES anim/blending_test.cpp LIBS ${ANIM_LIBS})
posecast_test(anim_mixer_test SOURCES anim/mixer_test.cpp LIBS ${ANIM_LIBS})
posecast_test(anim_root_motion_test SOURCES anim/root_motion_test.cpp LIBS ${ANIM_LIBS})
posecast_test(anim_gltf_import_test SOURCES anim/gltf_import_test.cpp LIBS ${ANIM_LIBS})
posecast_test(anim_gltf_errors_test SOURCES anim/gltf_errors_test.cpp LIBS ${ANIM_LIBS})

if(POSECAST_BUILD_APPS)
  posecast_test(client_sample_command_test SOURCES client/sample_command_test.cpp LIBS ${ANIM_LIBS})
  target_compile_definitions(client_sample_command_test PRIVATE POSECAST_CLIENT_BIN="$<TARGET_FILE:posecast-client>")
  add_dependencies(client_sample_command_test posecast-client)
endif()

add_subdirectory(proto)
posecast_test(vmc_test SOURCES vmc/vmc_test.cpp LIBS posecast_vmc posecast_anim posecast_test_support)
if(POSECAST_BUILD_APPS)
  posecast_test(server_test SOURCES server/server_test.cpp LIBS posecast_server posecast_client_lib posecast_test_support)
  posecast_test(server_ws_test SOURCES server/ws_test.cpp LIBS posecast_server posecast_client_lib)
  # Loopback UDP to an in-process server; every wait bounded (10 s), about 2 s when it passes.
  posecast_test(server_vmc_output_test SOURCES server/vmc_output_test.cpp LIBS posecast_server posecast_client_lib)
  posecast_test(server_vmc_input_test SOURCES server/vmc_input_test.cpp LIBS posecast_server posecast_client_lib)
  set_tests_properties(server_vmc_output_test server_vmc_input_test PROPERTIES TIMEOUT 60)
  # Loopback UDP to an in-process server; every wait bounded (10 s), about 3 s when it passes.
  posecast_test(server_udp_test SOURCES server/udp_test.cpp LIBS posecast_server posecast_client_lib)
  set_tests_properties(server_udp_test PROPERTIES TIMEOUT 60)
  posecast_test(server_scene_edit_test SOURCES server/scene_edit_test.cpp LIBS posecast_server posecast_client_lib)
  set_tests_properties(server_scene_edit_test PROPERTIES TIMEOUT 60)
  # A nats-server on a free loopback port, publishers and edges in-process
  # (PROTOCOL.md §13); skipped without nats-server; about 12 s when it passes.
  posecast_test(server_nats_test SOURCES server/nats_test.cpp LIBS posecast_server posecast_client_lib PkgConfig::NATS)
  set_tests_properties(server_nats_test PROPERTIES TIMEOUT 60)
  # Replaces malloc itself, which the sanitizers' runtimes own.
  if(NOT POSECAST_SANITIZE AND NOT POSECAST_TSAN)
    posecast_test(server_vmc_no_alloc_test SOURCES server/vmc_no_alloc_test.cpp LIBS posecast_server)
    set_tests_properties(server_vmc_no_alloc_test PROPERTIES TIMEOUT 60 RUN_SERIAL TRUE)
  endif()
  target_compile_definitions(server_ws_test PRIVATE POSECAST_PROJECT_VERSION="${PROJECT_VERSION}")
  posecast_test(server_scene_test SOURCES server/scene_test.cpp server/import_cache_test.cpp LIBS posecast_server)
  posecast_test(server_subscription_set_test SOURCES server/subscription_set_test.cpp LIBS posecast_server)
  posecast_test(server_control_handler_test SOURCES server/control_handler_test.cpp LIBS posecast_server)
  posecast_test(server_tick_parts_test SOURCES server/tick_parts_test.cpp LIBS posecast_server)
  posecast_test(server_avatar_sim_test SOURCES server/avatar_sim_test.cpp server/slot_pool_test.cpp LIBS posecast_server)
  set_tests_properties(server_avatar_sim_test PROPERTIES TIMEOUT 60)  # SlotPool.ThreadsTakeDifferentSlots
  posecast_test(server_tick_workers_test SOURCES server/tick_workers_test.cpp LIBS posecast_server posecast_client_lib posecast_test_support)
  set_tests_properties(server_tick_workers_test PROPERTIES TIMEOUT 60)
  posecast_test(server_io_threads_test SOURCES server/io_threads_test.cpp LIBS posecast_server posecast_client_lib posecast_test_support)
  set_tests_properties(server_io_threads_test PROPERTIES TIMEOUT 60)
  posecast_test(server_lod_budget_test SOURCES server/lod_budget_test.cpp server/lod_fill_test.cpp LIBS posecast_server)
  posecast_test(server_log_test SOURCES server/log_test.cpp LIBS posecast_server)
  posecast_test(packaging_service_unit_test SOURCES packaging/service_unit_test.cpp LIBS posecast_server)
  posecast_test(server_shared_data_test SOURCES server/shared_data_test.cpp LIBS posecast_server)
  posecast_test(server_no_alloc_test SOURCES server/no_alloc_test.cpp LIBS posecast_server posecast_client_lib)
  posecast_test(server_binary_test SOURCES server/server_binary_test.cpp LIBS posecast_client_lib)
  target_compile_definitions(server_binary_test PRIVATE POSECAST_SERVER_BIN="$<TARGET_FILE:posecast-server>"
    POSECAST_PROJECT_VERSION="${PROJECT_VERSION}")
  add_dependencies(server_binary_test posecast-server)
  posecast_test(client_render_test SOURCES client/render_test.cpp LIBS posecast_client_lib PkgConfig::STB)
  posecast_test(client_verify_test SOURCES client/verify_test.cpp LIBS posecast_client_lib)
  posecast_test(client_verify_command_test SOURCES client/verify_command_test.cpp LIBS nlohmann_json::nlohmann_json)
  target_compile_definitions(client_verify_command_test PRIVATE POSECAST_SERVER_BIN="$<TARGET_FILE:posecast-server>"
    POSECAST_CLIENT_BIN="$<TARGET_FILE:posecast-client>")
  add_dependencies(client_verify_command_test posecast-server posecast-client)
  # Threads and loopback peers; each wait inside is bounded, the whole well under a minute.
  posecast_test(client_error_test SOURCES client/client_error_test.cpp LIBS posecast_client_lib)
  set_tests_properties(client_error_test PROPERTIES TIMEOUT 60)
  # Kills and restarts the server binary; about 10 s when it passes, every wait bounded.
  # Two child processes on loopback UDP; vmc-dump stops itself after 3 s.
  posecast_test(client_vmc_dump_test SOURCES client/vmc_dump_test.cpp LIBS nlohmann_json::nlohmann_json Boost::headers posecast_vmc)
  target_compile_definitions(client_vmc_dump_test PRIVATE POSECAST_SERVER_BIN="$<TARGET_FILE:posecast-server>"
    POSECAST_CLIENT_BIN="$<TARGET_FILE:posecast-client>")
  add_dependencies(client_vmc_dump_test posecast-server posecast-client)
  set_tests_properties(client_vmc_dump_test PROPERTIES TIMEOUT 30)
  posecast_test(client_reconnect_test SOURCES client/reconnect_test.cpp LIBS nlohmann_json::nlohmann_json)
  target_compile_definitions(client_reconnect_test PRIVATE POSECAST_SERVER_BIN="$<TARGET_FILE:posecast-server>"
    POSECAST_CLIENT_BIN="$<TARGET_FILE:posecast-client>")
  add_dependencies(client_reconnect_test posecast-server posecast-client)
  set_tests_properties(client_reconnect_test PROPERTIES TIMEOUT 120)
  # Cadence and memory checks run alone: two at once on a 2-core CI machine would
  # measure each other.
  set_tests_properties(server_test server_ws_test server_no_alloc_test server_vmc_input_test
                       client_verify_command_test server_binary_test
                       client_reconnect_test PROPERTIES RUN_SERIAL TRUE)
  # The browser viewer in headless Chromium against the real server and `posecast-client
  # sample` (web/browser-test/viewer_test.mjs; ./dev setup installs Chromium and web/'s npm
  # packages). Not under the sanitizers: it checks the page, and an instrumented server only
  # makes its 60 s budget tighter. Alone: Chromium's software WebGL takes both CI cores.
  find_program(POSECAST_NODE node)
  if(POSECAST_NODE AND NOT POSECAST_SANITIZE AND NOT POSECAST_TSAN)
    add_test(NAME web_browser_test COMMAND ${POSECAST_NODE} ${PROJECT_SOURCE_DIR}/web/browser-test/viewer_test.mjs
             $<TARGET_FILE:posecast-server> $<TARGET_FILE:posecast-client> ${CMAKE_BINARY_DIR}/browser-test)
    set_tests_properties(web_browser_test PROPERTIES TIMEOUT 90 RUN_SERIAL TRUE)
  endif()
  if(POSECAST_BUILD_BENCH)
    posecast_test(loadtest_cpu_usage_test SOURCES loadtest/cpu_usage_test.cpp ${PROJECT_SOURCE_DIR}/bench/loadtest/cpu_usage.cpp
                  LIBS fmt::fmt Threads::Threads)
    posecast_test(loadtest_largest_holding_test SOURCES loadtest/largest_holding_test.cpp)
    # Starts the bare bound (posecast-loadtest --bare-server) and two loopback clients; about 0.3 s.
    posecast_test(loadtest_bare_server_test SOURCES loadtest/bare_server_test.cpp LIBS posecast_proto)
    target_compile_definitions(loadtest_bare_server_test PRIVATE POSECAST_LOADTEST_BIN="$<TARGET_FILE:posecast-loadtest>")
    add_dependencies(loadtest_bare_server_test posecast-loadtest)
    set_tests_properties(loadtest_bare_server_test PROPERTIES TIMEOUT 60)
    # Installs this build into a temporary prefix and runs only what was
    # installed (needs every binary, the load test included). About 3 s.
    add_test(NAME install_test COMMAND ${PROJECT_SOURCE_DIR}/tests/install/install_test.sh ${PROJECT_BINARY_DIR}
             ${PROJECT_SOURCE_DIR} ${PROJECT_VERSION} ${POSECAST_MAN_PAGES})
    set_tests_properties(install_test PROPERTIES TIMEOUT 120 RUN_SERIAL TRUE)
    # The .deb from this build (cpack) and its checks: about 15 s, most of it lintian.
    # POSECAST_DPKG_INSTALL_TEST=1 also installs and removes it (root; changes the machine).
    find_program(DPKG_DEB dpkg-deb)
    find_program(DPKG_SHLIBDEPS dpkg-shlibdeps)
    if(DPKG_DEB AND DPKG_SHLIBDEPS AND POSECAST_MAN_PAGES)
      add_test(NAME package_test COMMAND ${PROJECT_SOURCE_DIR}/tests/packaging/package_test.sh ${PROJECT_BINARY_DIR}
               ${PROJECT_SOURCE_DIR} ${PROJECT_VERSION})
      set_tests_properties(package_test PROPERTIES TIMEOUT 300)
    else()
      message(STATUS "package_test skipped: needs dpkg-deb, dpkg-shlibdeps and man pages (./dev setup installs them)")
    endif()
    # A few seconds of the load test with tiny N and M, so the tool cannot rot.
    add_test(NAME loadtest_smoke COMMAND posecast-loadtest --avatars 20 --clients 4 --per-client 5 --seconds 2
             --warmup 0.5 --max-late 1000 --max-dropped 1000)
    set_tests_properties(loadtest_smoke PROPERTIES TIMEOUT 60 RUN_SERIAL TRUE)
    # The same over UDP datagrams (the fleet decodes and acks), a few seconds.
    add_test(NAME loadtest_smoke_udp COMMAND posecast-loadtest --transport udp --avatars 20 --clients 4 --per-client 5
             --seconds 2 --warmup 0.5 --max-late 1000 --max-dropped 1000)
    set_tests_properties(loadtest_smoke_udp PROPERTIES TIMEOUT 60 RUN_SERIAL TRUE)
    # The same fleet against the bare epoll + writev bound afterwards (--bare).
    add_test(NAME loadtest_smoke_bare COMMAND posecast-loadtest --avatars 20 --clients 4 --per-client 5 --seconds 1
             --warmup 0.5 --bare --max-late 1000 --max-dropped 1000)
    set_tests_properties(loadtest_smoke_bare PROPERTIES TIMEOUT 60 RUN_SERIAL TRUE)
  endif()
endif()
posecast_test(netsim_impairment_test SOURCES netsim/impairment_test.cpp LIBS posecast_netsim)
if(POSECAST_BUILD_APPS)
  posecast_test(client_jitter_buffer_test SOURCES client/jitter_buffer_test.cpp LIBS posecast_client_lib posecast_netsim)
endif()
if(POSECAST_BUILD_APPS)
  posecast_test(client_udp_playout_test SOURCES client/udp_playout_test.cpp LIBS posecast_client_lib posecast_netsim)
endif()
