% A careful driver on a three-lane one-way road, in MDP-ProbLog.
%
% An extension of the paper's model (rules/driving.pl) to three lanes and to
% the speed of the car ahead. The ego may be in any lane; the regions are
% named relative to its lane (rules/three_lane.toml gives their extents):
% N ahead in its own lane; NW, W, SW ahead-left, beside-left and behind-left;
% NE, E, SE the same on the right. A region of a lane that is not there (the
% right-hand regions in the rightmost lane) is free. slower_N says the car
% ahead is slower than the ego by 1.5 m/s or more; in_right_lane and
% in_left_lane say where the ego is.
%
% The policy this program gives (tests/test_policy_models.py checks it in
% every state), which is what a careful driver on a European motorway does:
%
%   * a slower car ahead and the left lane clear (NW, W, SW free), not in the
%     leftmost lane: change_left, i.e. overtake on the left;
%   * a slower car ahead that cannot be passed on the left: keep_distance
%     (never pass it on the right: no change_right while slower_N);
%   * a car ahead that is not slower: keep_distance (nothing to gain by
%     overtaking a car that goes our speed);
%   * keep right: unless a slower car is ahead, change_right whenever there is
%     a lane on the right and it is clear ahead, beside and behind (NE, E,
%     SE); otherwise steady_motion when the lane ahead is free.
%
% One decision step is one manoeuvre. Declared in this order the fluents
% list the paper's four first, in its column order.

state_fluent(free_N).
state_fluent(free_NW).
state_fluent(free_SW).
state_fluent(free_W).
state_fluent(free_NE).
state_fluent(free_E).
state_fluent(free_SE).
state_fluent(slower_N).
state_fluent(in_right_lane).
state_fluent(in_left_lane).

action(keep_distance).
action(steady_motion).
action(change_left).
action(change_right).

% --- Transition model -------------------------------------------------------

% The lane ahead after a lane change is the new lane's: free when its regions
% ahead and beside were; a car there makes it unlikely (as the paper's
% overtaking rule).
0.9::free_N(1) :- free_NW(0), free_W(0), change_left.
0.05::free_N(1) :- not(free_NW(0)), change_left.
0.05::free_N(1) :- not(free_W(0)), change_left.
0.9::free_N(1) :- free_NE(0), free_E(0), change_right.
0.05::free_N(1) :- not(free_NE(0)), change_right.
0.05::free_N(1) :- not(free_E(0)), change_right.

% Staying in the lane the situation ahead changes little over one step; a car
% ahead that is not slower may pull away.
0.9::free_N(1) :- free_N(0), steady_motion.
0.9::free_N(1) :- free_N(0), keep_distance.
0.1::free_N(1) :- not(free_N(0)), slower_N(0), steady_motion.
0.1::free_N(1) :- not(free_N(0)), slower_N(0), keep_distance.
0.3::free_N(1) :- not(free_N(0)), not(slower_N(0)), steady_motion.
0.3::free_N(1) :- not(free_N(0)), not(slower_N(0)), keep_distance.

% A slower car ahead stays slower and stays ahead unless the ego leaves the lane.
0.9::slower_N(1) :- slower_N(0), steady_motion.
0.9::slower_N(1) :- slower_N(0), keep_distance.
0.05::slower_N(1) :- change_left.
0.05::slower_N(1) :- change_right.

% The cars beside move at about the ego's speed: a region keeps its state.
0.9::free_NW(1) :- free_NW(0).
0.1::free_NW(1) :- not(free_NW(0)).
0.9::free_W(1) :- free_W(0).
0.1::free_W(1) :- not(free_W(0)).
0.9::free_SW(1) :- free_SW(0).
0.1::free_SW(1) :- not(free_SW(0)).
0.9::free_NE(1) :- free_NE(0).
0.1::free_NE(1) :- not(free_NE(0)).
0.9::free_E(1) :- free_E(0).
0.1::free_E(1) :- not(free_E(0)).
0.9::free_SE(1) :- free_SE(0).
0.1::free_SE(1) :- not(free_SE(0)).

% Where the ego is: a lane change from the middle lane reaches an outer lane;
% one from an outer lane towards the middle leaves it.
in_right_lane(1) :- in_right_lane(0), not(change_left).
0.95::in_right_lane(1) :- not(in_right_lane(0)), not(in_left_lane(0)), change_right.
in_left_lane(1) :- in_left_lane(0), not(change_right).
0.95::in_left_lane(1) :- not(in_right_lane(0)), not(in_left_lane(0)), change_left.

% --- Reward model -----------------------------------------------------------

% The paper's: a free lane ahead is worth 5; crashes cost 30 (rear) and 10
% (side); keeping distance costs. Keeping right is worth a little, and a lane
% change costs a little effort.
utility(free_N(1), 5).
utility(rear_crash(1), -30).
utility(side_crash(1), -10).
utility(off_road(1), -50).
utility(keep_distance, -2).
utility(change_left, -1).
utility(change_right, -1).
utility(in_right_lane(1), 1).
utility(in_left_lane(1), -1).

% Running into the car ahead at cruise speed; less likely when it is not slower.
0.99::rear_crash(1) :- not(free_N(1)), slower_N(1), steady_motion.
0.5::rear_crash(1) :- not(free_N(1)), not(slower_N(1)), steady_motion.

% Changing lanes into a car: ahead in the target lane, beside it, or one
% closing from behind in it.
0.95::rear_crash(1) :- not(free_NW(1)), change_left.
0.95::side_crash(1) :- not(free_W(1)), change_left.
0.7::rear_crash(1) :- not(free_SW(0)), change_left.
0.95::rear_crash(1) :- not(free_NE(1)), change_right.
0.95::side_crash(1) :- not(free_E(1)), change_right.
0.7::rear_crash(1) :- not(free_SE(0)), change_right.

% Passing a slower car on its right is dangerous and not allowed.
utility(undertaking(1), -40).
undertaking(1) :- slower_N(0), change_right.

% There is no lane beyond the road's edge.
0.99::off_road(1) :- in_left_lane(0), change_left.
0.99::off_road(1) :- in_right_lane(0), change_right.
