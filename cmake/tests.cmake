# Every suite scripts/test.sh runs, registered with catkin (included at the end of
# CMakeLists.txt): `catkin_make run_tests` runs them, one JUnit result file each under
# build/test_results/bayes_stereo, and `catkin_test_results` counts them. scripts/test.sh calls
# the same targets.
if(NOT CATKIN_ENABLE_TESTING)
  return()
endif()
find_package(rostest REQUIRED)

set(BAYES_RESULTS ${CATKIN_TEST_RESULTS_DIR}/${PROJECT_NAME})
set(BAYES_SRC ${CMAKE_CURRENT_SOURCE_DIR})
set(BAYES_JUNIT "${PYTHON_EXECUTABLE} ${BAYES_SRC}/test/junit_run.py")
# The scripts find the workspace through BAYES_STEREO_WS (devel/ is CATKIN_DEVEL_PREFIX).
get_filename_component(BAYES_WS ${CATKIN_DEVEL_PREFIX} DIRECTORY)

# The core gtests (no roscore): one result file, a case per test.
catkin_run_tests_target(gtest core_tests gtest-core_tests.xml
  COMMAND "${BAYES_BIN_DIR}/bayes_stereo_core_tests --gtest_brief=1 --gtest_output=xml:${BAYES_RESULTS}/gtest-core_tests.xml"
  DEPENDENCIES bayes_stereo_core_tests)

# The script suites: one case each (the log beside the result lists their own cases).
function(bayes_script_test name)
  string(REPLACE ";" " " command "${ARGN}")  # one shell command line (run_tests.py runs it)
  catkin_run_tests_target(script ${name} script-${name}.xml
    COMMAND "env BAYES_STEREO_WS=${BAYES_WS} ${BAYES_JUNIT} ${BAYES_RESULTS}/script-${name}.xml ${name} ${command}")
endfunction()
bayes_script_test(fuzz_corpus ${BAYES_SRC}/test/fuzz/fuzz_corpus.sh ${BAYES_BIN_DIR})
bayes_script_test(cli_contract ${BAYES_SRC}/test/cli/cli_contract.sh ${BAYES_BIN_DIR})
bayes_script_test(structure ${PYTHON_EXECUTABLE} ${BAYES_SRC}/scripts/check_structure.py
  ${CATKIN_DEVEL_PREFIX}/lib)
# README.md's tables are those of config/default.yaml, docs/results.md and docs/benchmarks.md.
bayes_script_test(readme ${PYTHON_EXECUTABLE} ${BAYES_SRC}/scripts/make_readme.py --check)

# The rostests (each starts its own roscore on a private port).
file(GLOB BAYES_ROSTESTS CONFIGURE_DEPENDS ${BAYES_SRC}/test/ros/*.test)
foreach(t ${BAYES_ROSTESTS})
  add_rostest(${t})
endforeach()

# rviz with the shipped config under Xvfb while EuRoC frames play (screenshot in build/rviz/).
bayes_script_test(rviz_screenshot ${BAYES_SRC}/scripts/test_rviz.sh)
