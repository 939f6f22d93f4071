#!/usr/bin/env bash
# Issue 36, strike_ball: the demonstrations' head told the strike line. The fingers never open
# in strike_ball, so `next_event` is the end pose, which says where the ball was but only weakly
# which way it is struck (the tool ends 2 cm behind the ball's start, 7 cm up). The expert turns
# the fingers across the strike line, so `next_event@x`, 5 cm along the fingers' axis at that
# pose, names the line. Store: issue 33's protocol (300 free-view episodes through export and
# import), the cpu preset at 6,400 steps, beside the published `next_event` run (76% dev / 68%
# test). Chosen on the development seeds 100000-100049; the test seeds 200000-200049 run once,
# only if it beats the baseline's 38/50 there (the rule fixed before the run). Resumable.
set -euo pipefail
TASK=strike_ball BASELINE=38 exec bash "$(dirname "$0")/../insert_stick/run.sh"
