# Tests of client/control (agents on a reward): reward sources against an
# in-process server, the planner, the campaign records; the SAC agent and the
# learner loop.
reds_add_test(control_test SOURCES control_test.cc LIBS reds_control reds_server)
reds_add_test(sac_test SOURCES sac_test.cc LIBS reds_control)
