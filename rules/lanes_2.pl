% The right-lane model of a lane-named pair for the two-lane road.
%
% Drive with its partner: `ego-sim run --rules 0=rules/lanes_2.pl,1=rules/lanes_2_left.pl`:
% the policy of the lane the ego is in decides. Regions are named by lane, as
% in the same group's later models, not relative to the ego: in the right lane
% (E for the right-hand lane, W for the left-hand one),
%   free_NE  nobody ahead in the right lane (the ego's), up to 30 m;
%   free_NW, free_W, free_SW  nobody ahead, beside, behind in the left lane;
%   right_lane  the ego is in the right lane (always, where this model decides).
% rules/lanes_2.toml gives the extents.
%
% The policy (tests/test_policy_models.py checks it): cruise while the lane
% ahead is free; with a car ahead, change_lane to pass it when the left lane
% is clear ahead, beside and behind, otherwise keep_distance.

state_fluent(free_NE).
state_fluent(free_NW).
state_fluent(free_SW).
state_fluent(free_W).
state_fluent(right_lane).

action(keep_distance).
action(cruise).
action(change_lane).

% --- Transition model -------------------------------------------------------

% The other cars keep their lanes and about the ego's speed: each region keeps
% its state over one step, whatever the ego does.
0.9::free_NE(1) :- free_NE(0).
0.1::free_NE(1) :- not(free_NE(0)).
0.9::free_NW(1) :- free_NW(0).
0.1::free_NW(1) :- not(free_NW(0)).
0.9::free_W(1) :- free_W(0).
0.1::free_W(1) :- not(free_W(0)).
0.9::free_SW(1) :- free_SW(0).
0.1::free_SW(1) :- not(free_SW(0)).

% A lane change takes the ego to the other lane.
right_lane(1) :- right_lane(0), not(change_lane).
0.95::right_lane(1) :- not(right_lane(0)), change_lane.

% The lane ahead of the ego: the right lane's or the left lane's.
ahead_free(1) :- right_lane(1), free_NE(1).
ahead_free(1) :- not(right_lane(1)), free_NW(1).

% --- Reward model -----------------------------------------------------------

% Keeping distance and changing lanes cost a little; a crash costs much more than in the paper.
utility(ahead_free(1), 5).
utility(rear_crash(1), -60).
utility(side_crash(1), -60).
utility(keep_distance, -4).
utility(change_lane, -1).

% Only a car already ahead can be run into within one step.
0.99::rear_crash(1) :- not(free_NE(0)), not(free_NE(1)), cruise.
0.95::rear_crash(1) :- not(free_NW(1)), change_lane.
0.95::side_crash(1) :- not(free_W(1)), change_lane.
0.7::rear_crash(1) :- not(free_SW(0)), change_lane.
