% The paper's model (rules/driving.pl) with a rear-end crash worth -1 instead of -30: a deliberately worse
% policy (it keeps steady motion behind a car when the left lane is taken), for the comparison test.
% The behavior-selection MDP of the paper, in MDP-ProbLog.
%
% The ego car drives in the right lane of a two-lane one-way road. Each state
% fluent says whether a region around it is free of other cars (Fig. 2):
% N ahead in its own lane; NW, W, SW ahead-left, beside-left and behind-left
% in the left lane. One decision step is one behavior choice.
%
% The overtaking rules for free_N(1), the utilities and the three crash rules
% are the paper's (Sect. 4.1; the paper typesets ":-" as ":="). The paper
% gives no other transition rules; the ones marked "completion" fill in the
% rest of the model. Solved with gamma = 0.9 this program gives the paper's
% Table 1 in all 16 states (tests/test_policy_driving.py checks it).
%
% The fluents are declared in the column order of Table 1 (N, NW, SW, W), so
% the solver lists the states in the order of its rows.

state_fluent(free_N).
state_fluent(free_NW).
state_fluent(free_SW).
state_fluent(free_W).

action(keep_distance).
action(overtaking).
action(steady_motion).

% --- Transition model -------------------------------------------------------

% Paper: overtaking frees the road ahead when the left lane is free beside and
% ahead-left; a car there makes it unlikely.
0.9::free_N(1) :- free_NW(0), free_W(0), overtaking.
0.05::free_N(1) :- not(free_NW(0)), overtaking.
0.05::free_N(1) :- not(free_W(0)), overtaking.

% Completion: at steady speed the situation ahead changes little over one
% step: a free lane ahead stays free, and a car ahead stays ahead.
0.9::free_N(1) :- free_N(0), steady_motion.
0.1::free_N(1) :- not(free_N(0)), steady_motion.

% Completion: keeping distance follows the car ahead at its speed, so the
% region ahead keeps its state too (it is slower progress, not a way past).
0.9::free_N(1) :- free_N(0), keep_distance.
0.1::free_N(1) :- not(free_N(0)), keep_distance.

% Completion: cars in the left lane move at about the ego car's speed, so a
% left region keeps its state over one step whatever the ego car does.
0.9::free_NW(1) :- free_NW(0).
0.1::free_NW(1) :- not(free_NW(0)).
0.9::free_W(1) :- free_W(0).
0.1::free_W(1) :- not(free_W(0)).
0.9::free_SW(1) :- free_SW(0).
0.1::free_SW(1) :- not(free_SW(0)).

% --- Reward model (the paper's) ---------------------------------------------

utility(free_N(1), 5).
utility(rear_crash(1), -1).
utility(side_crash(1), -10).
utility(keep_distance, -10).
utility(overtaking, -1).

0.99::rear_crash(1) :- not(free_N(1)), steady_motion,
    not(keep_distance).
0.95::rear_crash(1) :- not(free_NW(1)), overtaking.
0.95::side_crash(1) :- not(free_W(1)), overtaking.
