# Tests of client/control (agents on a reward): reward sources against an
# in-process server, the planner, the campaign records.
reds_add_test(control_test SOURCES control_test.cc LIBS reds_control reds_server)
# The SAC agent and the learner loop (client/control/sac.h, learner.h). Until
# reds_control compiles sac.cc and learner.cc the test is left out, loudly.
get_target_property(REDS_CONTROL_SOURCES reds_control SOURCES)
if(REDS_CONTROL_SOURCES MATCHES "control/sac\\.cc")
  reds_add_test(sac_test SOURCES sac_test.cc LIBS reds_control)
else()
  message(WARNING "sac_test left out: reds_control does not build control/sac.cc and control/learner.cc")
endif()
