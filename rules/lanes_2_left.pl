% The left-lane model of a lane-named pair for the two-lane road (see
% rules/lanes_2.pl, the right-lane model). In the left lane:
%   free_NW  nobody ahead in the left lane (the ego's), up to 30 m;
%   free_NE, free_E, free_SE  nobody ahead, beside, behind in the right lane;
%   left_lane  the ego is in the left lane (always, where this model decides).
% rules/lanes_2_left.toml gives the extents.
%
% The policy (tests/test_policy_models.py checks it): keep right, i.e.
% change_lane back to the right lane as soon as it is clear ahead, beside and
% behind; otherwise cruise while the lane ahead is free, keep_distance if not.

state_fluent(free_NW).
state_fluent(free_NE).
state_fluent(free_SE).
state_fluent(free_E).
state_fluent(left_lane).

action(keep_distance).
action(cruise).
action(change_lane).

% --- Transition model -------------------------------------------------------

% As in the right-lane model: each region keeps its state over one step.
0.9::free_NW(1) :- free_NW(0).
0.1::free_NW(1) :- not(free_NW(0)).
0.9::free_NE(1) :- free_NE(0).
0.1::free_NE(1) :- not(free_NE(0)).
0.9::free_E(1) :- free_E(0).
0.1::free_E(1) :- not(free_E(0)).
0.9::free_SE(1) :- free_SE(0).
0.1::free_SE(1) :- not(free_SE(0)).

left_lane(1) :- left_lane(0), not(change_lane).
0.95::left_lane(1) :- not(left_lane(0)), change_lane.

ahead_free(1) :- left_lane(1), free_NW(1).
ahead_free(1) :- not(left_lane(1)), free_NE(1).

% --- Reward model -----------------------------------------------------------

% As the right-lane model, and the left lane is for passing: staying in it costs.
utility(ahead_free(1), 5).
utility(rear_crash(1), -60).
utility(side_crash(1), -60).
utility(keep_distance, -4).
utility(change_lane, -1).
utility(left_lane(1), -2).

% Only a car already ahead can be run into within one step.
0.99::rear_crash(1) :- not(free_NW(0)), not(free_NW(1)), cruise.
0.95::rear_crash(1) :- not(free_NE(1)), change_lane.
0.95::side_crash(1) :- not(free_E(1)), change_lane.
0.7::rear_crash(1) :- not(free_SE(0)), change_lane.
