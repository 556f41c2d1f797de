"""Streaming segmenter of thesis chapter 5: find the part of each pass where one cow stands alone.

Pipeline per sample (all O(1), computed for a whole chunk at once with numpy): gap / non-finite
check -> §5.1 zero-frequency filter (:class:`~services.segment.filters.ZeroFrequencyFilter`) ->
Fig. 5.4 transient detector on the filtered signal
(:class:`~services.segment.detector.SlidingDftMagnitude`, first non-zero bin) -> automatic zero
tracking and platform occupancy on the filtered load.

Both filters are causal; their outputs are stored *aligned* to the sample at the centre of
their windows (odd window lengths make the delays whole samples), so a detector maximum at
aligned index ``j`` is a transient between samples ``j - 1`` and ``j`` (or ``j`` and
``j + 1``).

Sections (§5.2): an *episode* is a stretch of occupied platform between two empty stretches
(the single case of §5.1 is an episode holding one cow).  Inside an episode, each new distinct
tag read starts a new section; the first section starts where the load comes on.  A section
is closed by the next cow's tag, by the platform becoming empty, by a gap in the samples or by
``section_timeout_s``.  It is published once every tag up to its end is known (tags may lag
the samples by up to ``tag_lateness_s``) and the detector is known ``pad`` samples past it.

Subsections: the prominent detector maxima around the section (search: ``find_transients``),
and the maxima of a longer two-window mean shift where the detector saw none (a slow cow's
gradual step-off, ``slow_detector_s``), cut the load into subsections. Neighbours with close
means are merged (§5.2: missing transition points). The section's own stretch runs from its
cow's step-on to the next cow's step-on, not from read to read: the tag is read some time
after the cow stepped on (antenna mid-platform, tag on the ear), so the end is moved back to
the last transient before the next read across which the load rises by a pair of legs
(``step_on_rel``); both step-ons are hard subsection boundaries. A subsection belongs to the
section holding its midpoint.

Choice (the cost, :class:`WholeCowCost`, kept apart from the search): duration >=
``min_alone_s`` between two physical transients, and a mean within ``weight_tol_rel`` of the
cow's reference weight.  Of the acceptable subsections the rightmost is chosen (§5.2: stage
"2" comes last before the section ends).  Its interval is the *core*: from the first to the
last sample within ``plateau_tol_rel`` of the subsection's median (the leg-by-leg transition
that a detector maximum only marks the middle of is left out), minus ``edge_guard_s`` at each
end, and never before the cow's own read (her hind legs are not on when her ear passes the
mid-platform antenna) -- in every section, the first of an episode too, where a cow whose
read was missed may have stood alone before her.  Additions to the thesis, because walking
cows make gait swings as large as the leg steps and overlap stages ("1+1", "1+2") can weigh
like the cow:

- a section with the episode's only read takes the first acceptable subsection, not the
  rightmost: no previous cow's overlap precedes her "2", and a second plateau that weighs
  like her is a cow that followed her unread;
- crowded sections keep only the rightmost ``min_alone_s - 2 * edge_guard_s`` of the core,
  and not when that core stops more than ``min_alone_s`` before the transient bounding it
  (what lies between is a stage no transient marked, not a leg-by-leg transition); up to
  ``crowd_keep_max_rel`` times that while the longer stretch stays one stage (a slow cow's
  gait swings slower than the crowd's stretch is long, and it always ends at the same phase
  of her stride: the shorter mean is biased);
- when no subsection matches the reference, the pieces between transients are judged
  unmerged (§5.2's merge of neighbours that weigh alike can join her "2" with a "1+1" into a
  stretch that weighs like neither); such a piece is kept only if its load stays within
  ``plateau_tol_rel`` of its median throughout;
- two acceptable plateaus with a two-cow load between them mean a missed read: not weighed,
  except behind another cow when that load is the only stage between them (her hind pair on,
  the previous cow's hind pair off: "1+1" - "1+2" - "2", §5.2; a change of cow takes two
  pairs off and two on); so do, under one read, two full-weight plateaus with a one-pair
  stage between them (a lone cow walks "1" - "2" - "1"), unless she came onto an empty
  platform with only her front pair on before her read and the antenna reads after the
  step-on: the first is then her "2" and the second a cow that followed her unread;
- no reference weight: a lone pass takes its highest long plateau; a crowded one is not
  weighed ("unweighable", with the reason) rather than guessed;
- no acceptable subsection: "unweighable", empty samples, the reason names the closest one;
- a lone pass without reference whose long plateau weighs far less than a shorter stage is
  one pair of legs, not her: "unweighable";
- last checks that need no transient (a missed one moves a boundary into the next stage,
  e.g. a slow cow's gradual step-off merging "2" with "1" and "1+1"): the two halves of the
  published interval weigh within ``plateau_split_rel`` of the level (one plateau), and it
  ends at least ``next_read_margin_rel`` of her own step-on-to-read time before the next
  cow's read (the next cow is on well before her ear reaches the antenna), or, when the next
  cow's step-on was not seen, ``unseen_step_on_margin_rel`` of it (1: in a crowd the next
  cow walks at her pace, so she was on that long before her read; down to
  ``unseen_step_on_near_rel`` when the stretch repeats with one gait as one cow alone does),
  and, when another cow shared the platform, it weighs within ``crowd_tol_rel`` of her
  reference (stages of two cows' legs can match within ``weight_tol_rel``; she changes by a
  few per cent between milkings, and her lone passes carry a real change into her
  reference); otherwise "unweighable" with the reason;
- a missed read leaves two cows in one section, and the rightmost stretch that weighs like her
  is then the next cow's: in a crowd the next cow's read comes about one read-to-read gap after
  hers (cows follow at about the same spacing and pace), so in a section that follows another
  cow's, whose section had a plateau weighing like that cow (she stood alone, so she was not
  followed too tightly), the interval must start within ``expected_read_gap_rel`` of the
  previous read-to-read gap after her read; behind a cow that never stood alone (followed
  too tightly: that gap is shorter than the crowd's spacing) within
  ``expected_read_gap_tight_rel`` of it, unless the antenna reads at the step-on; otherwise
  "unweighable" (a weight on the wrong cow costs more than none);
- a pass refused so, whose cow has a reference weight, gets a second look: at a slow walk in a
  crowd the legs step on and off one by one, the overlap stages around her "2" weigh like it
  and no transient or mean shift marks it; but while she stands alone a lifted hoof moves
  load to her other hooves on the platform, while a straddling cow moves it between platform
  and ground, so the load's swing changes where her "2" starts and ends
  (``swing_shift_curve``, ``swing_ratio``). The load is cut there too (no merge across those
  cuts), every rule above is applied again, and of the acceptable stretches the one that
  weighs closest to her reference is taken -- only if no other weighs within
  ``swing_unique_rel`` of it (else the one among those whose stillest ``min_alone_s`` swings
  ``swing_ratio`` times less than the others', if one does) and it stays within
  ``plateau_tol_rel`` of its median throughout; in a crowd its middle, not its right end, is
  kept (a swing change is only located to within its window, and a still stage can follow
  hers at a slow walk with no change at all);
- a pass that every later look still refuses gets the unmerged pieces' kept stretch, else
  the swing cut's stretch, after all when its load left ``plateau_tol_rel`` of its median
  only by gait swings: averaged over ``swing_smooth_s`` it stays within, and the averaging
  at least divides its largest departure by ``swing_smooth_gain`` (a heavy or lively cow
  swings by 6-13 % at a walk, and averaging a quarter of a second removes most of it; a pair
  of legs stepping on or off is a lasting level change that averaging does not shrink). Its
  start must be a transient or a swing change, not the section's start (her step-on or her
  read: that stage holds her front pair, "1+1" in a crowd); when her step-on was seen, it
  must start no later than her hind-on is due by the learned read phase (within
  ``hind_on_phase_tol``: a later one is the next cow's, whose read was missed); and it must
  not reach into an unread follower's plateau; a pass still refused gets the same look once
  more with the load also cut where its mean over ``slow_detector_s`` moves by
  ``plateau_tol_rel`` (``level_cut``: her front pair leaving as the next cow's steps on, "2"
  to "1+1", changes it by less than a pair of legs and no transient marks it);
- a crowded pass still refused gets a last look for her "2" as the one still stretch that
  weighs like her (``_still_stage``): the stillest ``min_alone_s`` window within
  ``weight_tol_rel`` of her reference, grown over its still neighbours, is taken when every
  other window that weighs like her swings ``swing_ratio`` times more and it stays within
  ``plateau_tol_rel`` of its median; its middle is kept and passes the last checks (a slow
  "1+1" can be as still as her "2": then none);
- a lone pass none of whose plateaus matches her reference is weighed as with no reference
  when the load shows one cow and that plateau weighs more than twice ``weight_tol_rel`` above
  it (a pair of legs never weighs more than the cow: the reference is too low), or more than
  ``weight_tol_rel`` below it on two lone passes in a row that agree (she lost weight, as at
  calving; once could be her front legs before she backed off); her weighings mend it;
- whatever chose it, a lone pass's plateau must not step inside: when a cow that follows (or
  led) her unread swaps a pair of legs for hers within a stride, no transient marks it and
  "1+1" weighs like one cow, so the plateau runs on into the other cow's stages; when the
  halves of any stretch a crowd would keep inside it differ by more than ``lone_step_ratio``
  times the halves tolerance, "unweighable" (``_step_inside``);
- nor last too long for her pace: a cow walking alone carries her whole weight for about
  (platform length - hoof spacing) / speed and her front pair alone for hoof spacing / speed,
  so their ratio is the scale's and the herd's, not her pace's; two cows that walk over it one
  behind the other, one of them unread, with no transient and no step between them (they weigh
  alike, and so does "1+1"), make one plateau of both "2"s and their overlap. A lone pass's
  plateau that lasts more than ``lone_pace_ratio`` times the median of that ratio over the last
  lone passes, on which she never stood still (``lone_still_rel``), is "unweighable"
  (``_two_walked``);
- where the antenna reads is learned (``read_phase``): on each episode leader with a
  reference, her read's place between her step-on (the load comes on) and her hind-on (it
  first weighs like her), a phase that does not depend on her pace. When it is near 0 (the
  thesis's antenna: cows "identified the time they stepped on the scale with front legs",
  §4.1) the next cow's read marks her step-on: a rise well before that read is this cow's own
  hind-on, and when no rise shows the step-on, this cow's stretch ends
  ``read_step_on_margin_s`` before the read. When it is near 1/2 (``mid_read_phase_tol``)
  and a crowded cow's plateau runs past the next cow's read with no transient between, so
  that neither end of her "2" was seen, her alone stage is centred between her read and the
  next cow's: the crowd's ``min_alone_s`` there is kept. A crowded pass every other rule
  refused gets the same stretch as a last look when it lies inside a plateau that weighs like
  her and stays within ``between_reads_flat_ratio`` times the flatness tolerance of its median
  (no rule above saw her "2", so the load itself must show one stage there); after every other
  look, also when it leaves that tolerance only by gait swings and its whole cycles agree
  within ``between_reads_swing_sigma_rel``. At any phase,
  a rise after a crowded cow's read is her own hind-on, not the next cow's step-on, when her
  step-on was seen and her read lies at the learned phase between the two
  (``hind_on_phase_tol``), and the next cow would otherwise have taken much longer from her
  step-on to her read than this cow (``hind_on_read_ratio``): at a slow walk the "1+1"
  before her hind-on is as still as her "2" and the swing cannot tell;
- a cow whose read was missed is weighed without a tag (``weigh_unread``) when the load
  shows her inside the section of a read cow with a reference: an *unread follower* (the
  read cow's section runs to the empty platform) whose "2" is the last full-weight plateau,
  followed only by her hind pair, after a stage that weighs like the read cow and a stage
  of two cows' legs or of one pair between; an *unread leader* (the read cow's section is
  the episode's first) whose "2" comes on from the empty platform with her front pair and
  ends before the read cow's read (the read cow is not alone before it). Her stretch is
  the crowd's ``min_alone_s`` at the end that a transient makes sure (the follower's
  front-off, the leader's hind-on); its halves must weigh alike. Behind a leader found so,
  the read cow is judged as a cow in a crowd whose step-on came no earlier than where the
  leader's "2" ended. Beside a follower, the read cow's own choice stands, unless she was
  refused in the whole section and came onto the empty platform first: she is then judged
  again before the follower, on the crowd's stretch from her own hind-on (the follower's
  step-on can hide in a "1+1") -- up to where a stage of two cows' legs or of one pair
  showed the follower, or, when none did, up to the follower's kept stretch; such a
  section teaches neither the read's phase nor a lone cow's swing;
- how much a lone cow's load swings is learned from the lone passes and episode leaders
  (``plateau_tolerances``): a herd or scale whose cows swing more alone than the one-plateau
  checks were set for (``lone_split_ref``, ``lone_flat_ref``) gets their tolerances scaled
  by it, never tightened.

Everything depends only on sample values, sample timestamps and tag timestamps: the decision
points (episode edges, section ends, peak-search windows) are functions of the data, and the
filters are exact per sample, so any chunking and any interleaving of tags (within the
lateness bound) gives the same crossings.
"""

from __future__ import annotations

import bisect
import collections
import math
from collections.abc import Callable
from dataclasses import dataclass, field, replace

import numpy as np

from services.estimate._base import WeightEstimate
from services.estimate.periodic import NO_PERIOD, ONE_PERIOD, estimate_cycles
from services.segment.detector import (
    MeanShiftDetector,
    SlidingDftMagnitude,
    find_transients,
    mean_shift_curve,
    swing_shift_curve,
    window_std,
)
from services.segment.filters import BlockWindowSum, ZeroFrequencyFilter, window_samples

__all__ = ["Crossing", "Segmenter", "SegmenterParams", "Subsection", "WholeCowCost",
           "describe_learned"]

# boundaries that are physical transients ("cut": a cow's step-on found from her tag read)
_REAL_EDGES = ("peak", "empty", "cut", "swing")


@dataclass(frozen=True)
class SegmenterParams:
    """Settings of the segmenter, validated at construction.

    Parameters
    ----------
    rate_hz : float
        Nominal sample rate in Hz (> 0). Window lengths are derived from it.
    min_alone_s : float
        Shortest time a cow must stand alone with four legs to be weighed (§5.2 time
        boundary, one second in the thesis), s, > 0.
    empty_threshold_kg : float
        Zero-corrected filtered load below which the platform counts as empty, kg, > 0.
    empty_hold_s : float
        The load must stay below ``empty_threshold_kg`` this long to end an episode, s, > 0.
    filter_window_s : float
        §5.1 noise filter window, s; must be shorter than the detector window.
    detector_window_s : float or None
        Fig. 5.4 detector window, s; ``None`` = ``min_alone_s / 2`` (two transients closer
        than the window merge, so it must not exceed ``min_alone_s``).
    transient_prominence_rel : float
        A detector maximum is a transient if its prominence is at least this fraction of
        the load level divided by pi (a step of that fraction of the load), in (0, 1).
    merge_rel : float
        Neighbouring subsections whose means differ by less than this fraction of the
        load level are merged, in [0, 1).
    weight_tol_rel : float
        A subsection matches a reference weight if its mean is within this fraction of it,
        in (0, 1).
    step_on_rel : float
        A transient is a cow's step-on if the load rises across it (means over a detector
        window each side) by at least this fraction of the load level, in (0, 1).
    plateau_tol_rel : float
        Plateau statistics: the core of a subsection is where the filtered load is within
        this fraction of the subsection's median, in (0, 1).
    edge_guard_s : float
        Trimmed from both ends of the core of the chosen subsection, s, >= 0.
    long_crossing_s : float
        A chosen interval longer than this marks the pass "long" (cow stood still), s, > 0.
    tag_lateness_s : float
        Longest delay between a tag's timestamp and its arrival after the samples of that
        time, s, >= 0.
    tag_early_s : float
        A tag read up to this long before an episode starts belongs to it, s, >= 0.
    section_timeout_s : float
        A section with no tag and no empty platform is closed after this long, s; must be
        greater than ``long_crossing_s``.
    zero_tau_s : float
        Window of the automatic zero tracking: the zero is the mean filtered load of the last
        this-many seconds of empty platform (of all the empty samples seen, at first), s, > 0.
        An empty sample joins it only once a filter window and ``edge_guard_s`` of empty
        platform followed it: the filtered load of a landing hoof is below
        ``empty_threshold_kg`` for that long before the load counts as on.
    start_zero_s : float
        The zero the tracking starts from: the median filtered load of the first this-many
        seconds, if that stretch is steady (peak to peak within half ``empty_threshold_kg``),
        else 0 kg. An indicator that was not zeroed, or a platform's dead weight, then does not
        make the platform look occupied for good (every crossing refused). A cow standing
        still at the very start would be taken as the zero; it is forgotten within
        ``zero_tau_s`` of empty platform after she leaves. s, >= 0 (0: start from 0 kg).
    max_gap_s : float or None
        A timestamp step longer than this is a gap; ``None`` = 2.5 sample periods.
    max_bridge_s : float
        A hole in the samples up to this long (missing samples, NaN samples, or both) between
        two finite samples is bridged: filled by linear interpolation in time, so a dropped
        serial frame or a short overload does not end the cow's crossing.  A longer hole is a
        gap, s, >= 0 (0: never bridge).
    trace_max_s : float
        The trace/transient queues keep at most this much history if nobody drains them, s.
    next_read_margin_rel : float
        A chosen interval must end this fraction of the cow's own step-on-to-read time
        before the next cow's read (the next cow is on by then), in [0, 1].
    unseen_step_on_margin_rel : float
        The same margin when the next cow's step-on was not seen (the stretch's right end is
        then not marked by it), in [0, 1]: 1 = in a crowd the next cow walks at this cow's
        pace, so she was on for this cow's whole step-on-to-read time before her read.
    unseen_step_on_near_rel : float
        A stretch that ends within ``unseen_step_on_margin_rel`` but not within this fraction
        of her own step-on-to-read time of the next cow's read is still weighed when it repeats
        with one gait (``unseen_step_on_max_sigma_rel``), in [0, unseen_step_on_margin_rel]
        (equal: never). A next cow who walks a little faster than her is on for less.
    unseen_step_on_max_sigma_rel : float
        Repeats with one gait: the whole-cycle (``cycles``) estimate over the stretch has a
        1-sigma uncertainty of at most this share of the weight, in [0, 1). One cow alone on a
        clean stretch: mostly under 0.2 % (development seeds); a stretch that holds the next
        cow's front pair: 0.2-1.9 %.
    expected_read_gap_rel : float
        In a section that follows another cow's (a read before hers in the episode) whose
        section had a plateau weighing like that cow, the chosen interval must start within this
        multiple of the time between that read and hers after her own read (a later start is
        where the next cow, whose read was missed, stands), > 0.
    expected_read_gap_near_rel : float
        The same when the antenna reads at the step-on (``read_near_step_on``): her own
        stretch then starts up to her step-on-to-hind-on time later after her read than with
        an antenna at mid-platform, and a missed next cow's a gap plus that time after it,
        >= ``expected_read_gap_rel``.
    expected_read_gap_tight_rel : float
        The same behind a cow whose section had no plateau weighing like her: the cow behind
        followed her too tightly for their read-to-read gap to show the crowd's spacing, and
        the next cow's read comes later than one such gap after hers. >=
        ``expected_read_gap_near_rel``, or 0: no such check behind her. On development seeds
        1-40 a stretch the tagged cow was rightly weighed on started up to 1.21 such gaps
        after her read, the unread next cow's at 1.77. Not judged when the antenna reads at
        the step-on (``read_near_step_on``): her own stretch then starts up to her
        step-on-to-hind-on time after her read, which such a gap does not bound (1.5 gaps
        refused 2 of 393 right weights on held-out seeds 1000-1002 with the antenna there).
    plateau_split_rel : float
        The two halves of a chosen interval must have means within this fraction of the
        level (reference weight, else the interval mean), in (0, 1].
    slow_detector_s : float or None
        Half-window of a second, longer transient search (two-window mean shift) for
        gradual transients the detector misses, s; ``None`` = twice the detector window
        (1 s at the defaults: gait swings average out), 0 = off, else at least the
        detector window.
    swing_ratio : float
        Second look at a refused pass with a reference weight: the load is also cut where
        its standard deviation over ``slow_detector_s`` changes by this factor between the
        two windows (a straddling stage meets a standing one, ``swing_shift_curve``), no
        merge across those cuts, and the stretch that weighs closest to the reference is
        taken; > 1, or 0 = off.
    swing_floor_rel : float
        Standard deviation below which a window counts as still in that search, fraction
        of the load level, >= 0.
    swing_unique_rel : float
        In that search, when a second stretch weighs within this fraction of the reference,
        the one whose stillest ``min_alone_s`` swings ``swing_ratio`` times less than the
        others' is taken, and none if no one does, in (0, 1).
    read_phase_n : int
        The antenna's place is learned from the last this many episode leaders (the first cow
        of an episode, with a reference weight): her read's time between her step-on and her
        hind-on, 0 = at the step-on, 1 = at the hind-on (see
        :meth:`Segmenter.read_phase`), >= 1.
    read_near_step_on : float
        When that learned phase is at most this, the antenna reads the tag as the cow steps
        on (thesis §4.1), and the next cow's read marks her step-on: a crowded section whose
        next step-on no rise shows ends ``read_step_on_margin_s`` before that read, and a
        rise more than this fraction of the read-to-read gap (plus that margin) before the
        next read is the cow's own hind-on, not the next cow's step-on; 0 or less = off.
    read_step_on_margin_s : float
        That margin: the reader's latency and the time a step-on takes, s, >= 0.
    swing_learn_n : int
        How much a cow's load swings while she stands alone is learned from the last this
        many lone passes and episode leaders (see :meth:`Segmenter.plateau_tolerances`),
        >= 0 (0 = off).
    lone_split_ref, lone_flat_ref : float
        The swing of a lone cow's alone stage that ``plateau_split_rel`` and
        ``plateau_tol_rel`` were set for: over a stretch of ``min_alone_s - 2 *
        edge_guard_s``, the difference of its halves' means and the largest departure from
        its median, as fractions of the level, that one stretch in ten exceeds (median over
        lone passes of development seeds 1-3, default physics: 0.032 and 0.062), > 0.
    swing_scale_min, swing_scale_max : float
        The learned swing over those references scales both tolerances when it exceeds
        ``swing_scale_min`` (below, the scatter of a median of a few passes), up to
        ``swing_scale_max``; 1 <= min <= max.
    lone_step_ratio : float
        A lone pass's plateau is refused when the halves of a stretch a crowd would keep
        (``min_alone_s - 2 * edge_guard_s``) anywhere inside it differ by more than this
        many times the halves tolerance for such a stretch (``plateau_tolerances``): a stage
        change no transient marked, as when a cow that followed or led her unread swapped a
        pair of legs for hers. Her own "2" stays within about 1.3 times that (the 99th
        percentile of lone passes, development seeds 1-40, both physics), > 1, or 0 = off.
    lone_pace_ratio : float
        A lone pass's plateau (her hind-on to her front-off) is refused when it lasts more
        than this many times her front pair's stage (the load coming on to her hind-on) over
        the median of that ratio on the last ``swing_learn_n`` lone passes on which the cow
        walked, and she never stood still on it: two cows walked over it one behind the
        other. On development seeds 1-40 a lone cow's ratio stayed within 1.9 times the
        median of all, two cows' merged plateau 2.5-4.2 times; > 1, or 0 = off. Until two
        lone passes are learned nothing is refused so.
    lone_still_rel : float
        She stood still on a plateau where the filtered load's standard deviation over
        ``min_alone_s`` falls below this fraction of its mean (a stop makes a plateau long
        without a second cow). Development seeds 1-40: lone cows that stopped at most 0.17 %
        / 0.24 % (alt physics: noisier cells), cows that walked at least 0.63 % / 0.65 %;
        in (0, 1).
    crowd_keep_max_rel : float
        A crowd's stretch bounded on the right by a transient (her front pair leaving) is
        kept longer than ``min_alone_s - 2 * edge_guard_s``, up to this many times that,
        as long as it stays one stage (within the flatness tolerance of its median, halves
        alike; see :meth:`Segmenter._crowd_right`), >= 1 (1 = never longer).
    mid_read_phase_tol : float
        A crowded cow's plateau that runs past the next cow's read with no transient between
        (neither end of her "2" seen) is weighed on the crowd's ``min_alone_s`` centred
        between her read and the next cow's when the learned read phase is within this of
        1/2 (see :meth:`Segmenter._between_reads`), in [0, 0.5); 0 = off.
    hind_on_phase_tol : float
        A rise after a crowded cow's read is her own hind-on, not the next cow's step-on,
        when her step-on was seen and her read lies between that step-on and the rise at the
        learned read phase, within this fraction of it, and the next cow's read comes at
        least ``hind_on_read_ratio`` times her own step-on-to-read time after the rise (see
        :meth:`Segmenter._hind_on_by_phase`), in [0, 1); 0 = off.
    hind_on_read_ratio : float
        That ratio, >= 0.
    swing_smooth_s : float
        A pass every other rule refused is weighed on the unmerged pieces' or the swing cut's
        stretch when its load leaves the flatness tolerance only by gait swings: its moving
        mean over this many seconds stays within the tolerance of its median and departs at
        most 1 / ``swing_smooth_gain`` as far as the load itself (see
        :meth:`Segmenter._swings_only`), in [0, ``min_alone_s``); 0 = off.
    swing_smooth_gain : float
        That factor, >= 1.
    level_cut : bool
        A pass every other look refused gets one more: the swing cut with the load also cut
        where its mean over ``slow_detector_s`` moves by ``plateau_tol_rel`` of the level,
        its stretch judged as the swing cut's is.
    between_reads_flat_ratio : float
        A crowded pass every other rule refused is weighed on that stretch when it lies
        inside the core of a subsection weighing within ``weight_tol_rel`` of her reference
        and the load on it stays within this many times the flatness tolerance
        (``plateau_tolerances``) of its median, > 0 (see :meth:`Segmenter._last_between_reads`).
    between_reads_swing_sigma_rel : float
        After every other look refused a crowded pass, that stretch is also taken when its
        load leaves the tolerance only by gait swings (``swing_smooth_s``,
        ``swing_smooth_gain``) and its whole-cycle weight is uncertain by at most this
        fraction of it, in [0, 1); 0 = off (see :meth:`Segmenter._last_between_reads`).
    crowd_tol_rel : float
        When another cow shared the platform, the published interval must weigh within this
        fraction of her reference weight (a tighter bar than ``weight_tol_rel``, which picks
        the stage), in (0, 1]; 1 = off. The bar must leave room for the reference's own error:
        with references 4 % off (1 sd; a herd file weighed weeks before), 6 % cost 6 points
        of the weighable passes weighed and 8 % cost 2 (development seeds 1-20).
    search : str
        Where the transients are: ``"dft"`` (thesis Fig. 5.4, ``|X(1)|`` of a sliding DFT)
        or ``"meanshift"`` (two-window mean-shift change-point scan); the cost is the same.
    weigh_unread : bool
        Publish a cow whose read was missed, found in a read cow's section (an unread leader
        or follower, see the module notes), as a crossing of her own with no tag.
    """

    rate_hz: float = 100.0
    min_alone_s: float = 1.0
    empty_threshold_kg: float = 50.0
    empty_hold_s: float = 0.3
    filter_window_s: float = 0.1
    detector_window_s: float | None = None
    transient_prominence_rel: float = 0.15
    merge_rel: float = 0.08
    plateau_tol_rel: float = 0.05
    step_on_rel: float = 0.2
    weight_tol_rel: float = 0.1
    edge_guard_s: float = 0.1
    long_crossing_s: float = 5.0
    tag_lateness_s: float = 2.0
    tag_early_s: float = 1.0
    section_timeout_s: float = 60.0
    zero_tau_s: float = 5.0
    start_zero_s: float = 1.0
    max_gap_s: float | None = None
    max_bridge_s: float = 0.1
    trace_max_s: float = 600.0
    search: str = "dft"
    next_read_margin_rel: float = 0.5
    unseen_step_on_margin_rel: float = 1.0
    unseen_step_on_near_rel: float = 0.6
    unseen_step_on_max_sigma_rel: float = 0.002
    plateau_split_rel: float = 0.05
    expected_read_gap_rel: float = 1.0
    expected_read_gap_near_rel: float = 1.3
    expected_read_gap_tight_rel: float = 1.5
    slow_detector_s: float | None = None
    swing_ratio: float = 2.5
    swing_floor_rel: float = 0.01
    swing_unique_rel: float = 0.05
    crowd_tol_rel: float = 0.08
    read_phase_n: int = 25
    read_near_step_on: float = 0.25
    read_step_on_margin_s: float = 0.25
    swing_learn_n: int = 25
    lone_split_ref: float = 0.032
    lone_flat_ref: float = 0.062
    swing_scale_min: float = 1.2
    swing_scale_max: float = 2.0
    lone_step_ratio: float = 3.0
    lone_pace_ratio: float = 3.0
    lone_still_rel: float = 0.004
    crowd_keep_max_rel: float = 2.0
    mid_read_phase_tol: float = 0.2
    hind_on_phase_tol: float = 0.25
    hind_on_read_ratio: float = 1.5
    between_reads_flat_ratio: float = 1.5
    between_reads_swing_sigma_rel: float = 0.01
    swing_smooth_s: float = 0.25
    swing_smooth_gain: float = 2.0
    level_cut: bool = True
    weigh_unread: bool = True

    def __post_init__(self) -> None:
        def positive(name: str) -> None:
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be a finite number > 0, got {v!r}")

        def non_negative(name: str) -> None:
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise ValueError(f"{name} must be a finite number >= 0, got {v!r}")

        for name in ("rate_hz", "min_alone_s", "empty_threshold_kg", "empty_hold_s",
                     "filter_window_s", "long_crossing_s", "zero_tau_s", "trace_max_s",
                     "expected_read_gap_rel", "lone_split_ref", "lone_flat_ref",
                     "between_reads_flat_ratio"):
            positive(name)
        for name in ("edge_guard_s", "tag_lateness_s", "tag_early_s", "max_bridge_s",
                     "start_zero_s", "read_step_on_margin_s"):
            non_negative(name)
        if not (isinstance(self.crowd_keep_max_rel, (int, float))
                and 1 <= self.crowd_keep_max_rel < math.inf):
            raise ValueError("crowd_keep_max_rel must be a finite number >= 1, got "
                             f"{self.crowd_keep_max_rel!r}")
        if not (isinstance(self.read_phase_n, int) and self.read_phase_n >= 1):
            raise ValueError(f"read_phase_n must be an integer >= 1, got {self.read_phase_n!r}")
        if not (isinstance(self.swing_learn_n, int) and self.swing_learn_n >= 0):
            raise ValueError(f"swing_learn_n must be an integer >= 0, got {self.swing_learn_n!r}")
        if not (isinstance(self.swing_scale_min, (int, float))
                and isinstance(self.swing_scale_max, (int, float))
                and 1 <= self.swing_scale_min <= self.swing_scale_max < math.inf):
            raise ValueError("swing_scale_min and swing_scale_max must satisfy 1 <= min <= max "
                             f"(finite), got {self.swing_scale_min!r} and {self.swing_scale_max!r}")
        if not (isinstance(self.between_reads_swing_sigma_rel, (int, float))
                and 0 <= self.between_reads_swing_sigma_rel < 1):
            raise ValueError("between_reads_swing_sigma_rel must be in [0, 1), got "
                             f"{self.between_reads_swing_sigma_rel!r}")
        if not isinstance(self.weigh_unread, bool):
            raise ValueError(f"weigh_unread must be True or False, got {self.weigh_unread!r}")
        if not (isinstance(self.read_near_step_on, (int, float))
                and math.isfinite(self.read_near_step_on)):
            raise ValueError(f"read_near_step_on must be a finite number, got "
                             f"{self.read_near_step_on!r}")
        if not (isinstance(self.expected_read_gap_near_rel, (int, float))
                and self.expected_read_gap_near_rel >= self.expected_read_gap_rel):
            raise ValueError("expected_read_gap_near_rel must be >= expected_read_gap_rel "
                             f"({self.expected_read_gap_rel}), got "
                             f"{self.expected_read_gap_near_rel!r}")
        if not (isinstance(self.expected_read_gap_tight_rel, (int, float))
                and (self.expected_read_gap_tight_rel == 0
                     or self.expected_read_gap_near_rel <= self.expected_read_gap_tight_rel
                     < math.inf)):
            raise ValueError("expected_read_gap_tight_rel must be 0 (off) or finite and >= "
                             f"expected_read_gap_near_rel ({self.expected_read_gap_near_rel}), "
                             f"got {self.expected_read_gap_tight_rel!r}")
        if self.search not in ("dft", "meanshift"):
            raise ValueError(f"search must be 'dft' or 'meanshift', got {self.search!r}")
        if self.detector_window_s is not None:
            positive("detector_window_s")
        if self.max_gap_s is not None:
            positive("max_gap_s")
        if self.detector_s > self.min_alone_s:
            raise ValueError(
                f"detector_window_s={self.detector_s} must not exceed min_alone_s="
                f"{self.min_alone_s}: transients closer than the window cannot be resolved")
        if self.filter_window_s >= self.detector_s:
            raise ValueError(
                f"filter_window_s={self.filter_window_s} must be shorter than "
                f"detector_window_s={self.detector_s}")
        if window_samples(self.rate_hz, self.detector_s) < 3:
            raise ValueError(
                f"detector window {self.detector_s} s at rate_hz={self.rate_hz} is under 3 samples")
        for name in ("transient_prominence_rel", "weight_tol_rel", "plateau_tol_rel",
                     "step_on_rel"):
            v = getattr(self, name)
            if not 0 < v < 1:
                raise ValueError(f"{name} must be in (0, 1), got {v!r}")
        if not 0 <= self.next_read_margin_rel <= 1:
            raise ValueError(
                f"next_read_margin_rel must be in [0, 1], got {self.next_read_margin_rel!r}")
        if not 0 <= self.unseen_step_on_margin_rel <= 1:
            raise ValueError("unseen_step_on_margin_rel must be in [0, 1], got "
                             f"{self.unseen_step_on_margin_rel!r}")
        if not (isinstance(self.unseen_step_on_near_rel, (int, float))
                and 0 <= self.unseen_step_on_near_rel <= self.unseen_step_on_margin_rel):
            raise ValueError("unseen_step_on_near_rel must be in [0, unseen_step_on_margin_rel="
                             f"{self.unseen_step_on_margin_rel!r}], got {self.unseen_step_on_near_rel!r}")
        if not (isinstance(self.unseen_step_on_max_sigma_rel, (int, float))
                and 0 <= self.unseen_step_on_max_sigma_rel < 1):
            raise ValueError("unseen_step_on_max_sigma_rel must be in [0, 1), got "
                             f"{self.unseen_step_on_max_sigma_rel!r}")
        if not 0 < self.plateau_split_rel <= 1:
            raise ValueError(
                f"plateau_split_rel must be in (0, 1], got {self.plateau_split_rel!r}")
        if self.slow_detector_s is not None:
            non_negative("slow_detector_s")
        if 0 < self.slow_s < self.detector_s:
            raise ValueError(
                f"slow_detector_s={self.slow_s} must be 0 (off) or at least "
                f"detector_window_s={self.detector_s}")
        non_negative("swing_ratio")
        non_negative("swing_floor_rel")
        non_negative("lone_step_ratio")
        if 0 < self.lone_step_ratio <= 1:
            raise ValueError(f"lone_step_ratio must be > 1 or 0 (off), got {self.lone_step_ratio!r}")
        if not (isinstance(self.lone_pace_ratio, (int, float))
                and (self.lone_pace_ratio == 0 or 1 < self.lone_pace_ratio < math.inf)):
            raise ValueError(f"lone_pace_ratio must be > 1 and finite, or 0 (off), got "
                             f"{self.lone_pace_ratio!r}")
        if not (isinstance(self.lone_still_rel, (int, float)) and 0 < self.lone_still_rel < 1):
            raise ValueError(f"lone_still_rel must be in (0, 1), got {self.lone_still_rel!r}")
        if not (isinstance(self.mid_read_phase_tol, (int, float))
                and 0 <= self.mid_read_phase_tol < 0.5):
            raise ValueError(f"mid_read_phase_tol must be in [0, 0.5), got {self.mid_read_phase_tol!r}")
        if not 0 <= self.hind_on_phase_tol < 1:
            raise ValueError(f"hind_on_phase_tol must be in [0, 1), got {self.hind_on_phase_tol!r}")
        non_negative("hind_on_read_ratio")
        non_negative("swing_smooth_s")
        if not self.swing_smooth_s < self.min_alone_s:
            raise ValueError(f"swing_smooth_s must be < min_alone_s={self.min_alone_s}, got "
                             f"{self.swing_smooth_s!r}")
        if not (isinstance(self.swing_smooth_gain, (int, float)) and self.swing_smooth_gain >= 1):
            raise ValueError(f"swing_smooth_gain must be >= 1, got {self.swing_smooth_gain!r}")
        if 0 < self.swing_ratio <= 1:
            raise ValueError(f"swing_ratio must be > 1 or 0 (off), got {self.swing_ratio!r}")
        if not 0 < self.swing_unique_rel < 1:
            raise ValueError(f"swing_unique_rel must be in (0, 1), got {self.swing_unique_rel!r}")
        if not 0 < self.crowd_tol_rel <= 1:
            raise ValueError(f"crowd_tol_rel must be in (0, 1], got {self.crowd_tol_rel!r}")
        if not 0 <= self.merge_rel < 1:
            raise ValueError(f"merge_rel must be in [0, 1), got {self.merge_rel!r}")
        if 2 * self.edge_guard_s >= self.min_alone_s:
            raise ValueError(
                f"2 * edge_guard_s={2 * self.edge_guard_s} must be < min_alone_s={self.min_alone_s}")
        if not self.section_timeout_s > self.long_crossing_s:
            raise ValueError(
                f"section_timeout_s={self.section_timeout_s} must exceed "
                f"long_crossing_s={self.long_crossing_s}")

    @property
    def detector_s(self) -> float:
        """Effective detector window in s (``min_alone_s / 2`` unless set)."""
        return self.min_alone_s / 2 if self.detector_window_s is None else self.detector_window_s

    @property
    def slow_s(self) -> float:
        """Effective half-window of the slow transient search, s (0 = off)."""
        return 2 * self.detector_s if self.slow_detector_s is None else self.slow_detector_s

    @property
    def gap_s(self) -> float:
        """Effective largest timestamp step that is not a gap, s."""
        return 2.5 / self.rate_hz if self.max_gap_s is None else self.max_gap_s


@dataclass(frozen=True)
class Crossing:
    """One section of the force signal and the part of it where one cow stood alone.

    Intervals are half-open [start, end) in global sample indices (0 = first sample ever
    fed); times int ns.

    Attributes
    ----------
    index : int
        0, 1, 2, ... in order of publication.
    tag : str or None
        The cow's tag, ``None`` when no read belongs to the section.
    tag_source : str
        ``"read"`` (a read in the section), ``"inferred"`` or ``"none"``.  This version
        never infers a tag: a pass with no read gets ``None`` / ``"none"`` and says so in
        ``reason`` (guessing the cow from the weight alone risks the wrong cow).
    t_on_ns, t_off_ns : int
        Section start (first load on / tag read) and end (platform empty / next tag), ns.
    start, end : int
        Chosen interval (alone, four legs), sample indices; equal when unweighable.
    t_start_ns, t_end_ns : int
        Times of ``start`` and of the last chosen sample plus one period, ns.
    stages : tuple of str
        Labels of the subsections of the section, in time order ("1", "2", "1+1", "2+1",
        "1+2"; "0" for an empty stretch), from their load relative to the cow's weight.
    crowded : bool
        Another cow shared the platform during the section.
    status : str
        ``"ok"``, ``"unweighable"`` or ``"long"`` (cow stood still, > ``long_crossing_s``).
    reason : str
        Why this choice (human-readable).
    samples_kg : numpy.ndarray, shape (end - start,), float64
        Raw (unfiltered) force samples of [start, end) minus the tracked zero, kg.
    rate_hz : float
        Nominal sample rate, Hz.
    """

    index: int
    tag: str | None
    tag_source: str
    t_on_ns: int
    t_off_ns: int
    start: int
    end: int
    t_start_ns: int
    t_end_ns: int
    stages: tuple[str, ...]
    crowded: bool
    status: str
    reason: str
    samples_kg: np.ndarray
    rate_hz: float


@dataclass(frozen=True)
class Subsection:
    """Stretch between two boundaries of the load signal (sample indices, half-open).

    Attributes
    ----------
    start, end : int
        Boundaries (transient positions or episode edges), global sample indices.
    left, right : str
        Boundary kinds: ``"peak"`` (detector maximum), ``"empty"`` (load came on / went
        off), ``"gap"``, ``"clip"`` (edge of the search window) or ``"flush"``.
    mean_kg, std_kg : float
        Mean and standard deviation of the filtered zero-corrected load on the core, kg.
    core_start, core_end : int
        The plateau proper: the stretch from the first to the last sample within
        ``plateau_tol_rel`` of the subsection's median load, minus ``edge_guard_s`` at
        each end (global sample indices, half-open; equal if there is none).
    """

    start: int
    end: int
    left: str
    right: str
    mean_kg: float
    std_kg: float
    core_start: int
    core_end: int


class WholeCowCost:
    """"Is this interval one whole cow?" — the cost, separate from the transient search.

    Parameters
    ----------
    params : SegmenterParams
        Supplies ``rate_hz``, ``min_alone_s`` and ``weight_tol_rel``.
    """

    def __init__(self, params: SegmenterParams) -> None:
        self.params = params
        self.min_len = int(math.ceil(params.min_alone_s * params.rate_hz - 1e-9))

    def judge(self, sub: Subsection, reference_kg: float | None) -> tuple[bool, str]:
        """Decide whether ``sub`` can be the cow alone with four legs.

        Parameters
        ----------
        sub : Subsection
            Candidate subsection.
        reference_kg : float or None
            The identified cow's reference weight, kg; ``None`` if unknown.

        Returns
        -------
        ok : bool
            True if the duration test (§5.2, >= ``min_alone_s`` between two physical
            transients) and, when a reference is known, the weight match pass.
        why : str
            The failed test, or "" when ``ok``.
        """
        p = self.params
        if sub.left not in _REAL_EDGES or sub.right not in _REAL_EDGES:
            return False, f"bounded by {sub.left}/{sub.right}, not by transients"
        if sub.end - sub.start < self.min_len:
            return False, f"{(sub.end - sub.start) / p.rate_hz:.2f} s < {p.min_alone_s} s"
        if sub.core_end - sub.core_start < self.min_len // 2:
            return False, (f"plateau core {(sub.core_end - sub.core_start) / p.rate_hz:.2f} s"
                           f" < {p.min_alone_s / 2} s")
        if reference_kg is not None and abs(sub.mean_kg - reference_kg) > p.weight_tol_rel * abs(
            reference_kg
        ):
            return False, f"mean {sub.mean_kg:.0f} kg vs reference {reference_kg:.0f} kg"
        return True, ""


@dataclass
class _Episode:
    start: int
    left: str
    zero_kg: float
    end: int | None = None
    right: str | None = None
    tags_seen: set[str] = field(default_factory=set)
    boundaries: list[tuple[int, int, str]] = field(default_factory=list)  # (idx, t_ns, tag)
    sec_start: int = 0
    sec_cut: int = 0  # where the section's cow stepped on (domain start of its subsections)
    sec_t_ns: int = 0
    sec_left: str = "empty"
    sec_tag: str | None = None
    sec_source: str = "none"
    n_reads: int = 0
    sec_read: int | None = None  # index of the section cow's own (first) tag read
    prev_read: int | None = None  # the previous section's cow's read in this episode, if any
    prev_alone: bool = False  # ... and her section had a plateau that weighs like her
    sec_alone_seen: bool = False  # the closed section had a plateau that weighs like its cow
    unread_leader: bool = False  # a cow whose read was missed led the episode (found in its first section)

    @property
    def crowd(self) -> bool:
        """Another cow shared the platform: a second read, or an unread leader found."""
        return self.n_reads >= 2 or self.unread_leader


@dataclass
class _Run:
    """A run of finite samples: its on-demand detector and where its input starts."""

    det: SlidingDftMagnitude | MeanShiftDetector
    r0: int | None = None  # aligned index of the detector's first input (first full filter window)
    f_end: int = 0  # aligned filtered values are known up to here (exclusive)
    q_next: int = 0  # next input the run's own detector takes
    done: list[list[int]] = field(default_factory=list)  # inputs computed: disjoint [a, b), sorted

    def missing(self, a: int, b: int) -> list[tuple[int, int]]:
        """The parts of inputs ``[a, b)`` not computed yet."""
        out, pos = [], a
        for d0, d1 in self.done:
            if d1 <= pos:
                continue
            if d0 >= b:
                break
            if d0 > pos:
                out.append((pos, d0))
            pos = max(pos, d1)
        if pos < b:
            out.append((pos, b))
        return out

    def add_done(self, a: int, b: int) -> None:
        """Note inputs ``[a, b)`` as computed (merged with their neighbours)."""
        merged: list[list[int]] = []
        for d in sorted([*self.done, [a, b]]):
            if merged and d[0] <= merged[-1][1]:
                merged[-1][1] = max(merged[-1][1], d[1])
            else:
                merged.append(list(d))
        self.done = merged


def describe_learned(learned: dict[str, float | int | bool | None]) -> str:
    """One line on :meth:`Segmenter.learned` for a log or a summary."""
    ph = learned["read_phase"]
    if ph is None:
        antenna = "antenna place not learned yet (no episode leader with a reference weight)"
    else:
        where = "as the cow steps on" if learned["read_at_step_on"] else "after her step-on"
        antenna = (f"antenna reads {where} (phase {ph:.2f} from {learned['leaders']} "
                   "episode leader(s))")
    return (f"{antenna}; one-plateau tolerances {learned['plateau_split_rel']:.1%} (halves) / "
            f"{learned['plateau_tol_rel']:.1%} (flatness) from {learned['swing_passes']} "
            "lone pass(es) and episode leader(s)")


#: Version of :meth:`Segmenter.learned_state`'s layout; a file of another version is refused.
LEARNED_STATE_VERSION = 1


def check_learned_state(state: object) -> dict[str, object]:
    """A learned state (:meth:`Segmenter.learned_state`) checked and normalised.

    Raises ``ValueError`` saying what is wrong: it comes from a file a technician can edit or
    a disk can corrupt, and a wrong antenna phase or swing would silently move every weight.
    """
    if not isinstance(state, dict):
        raise ValueError(f"learned state must be a JSON object, not {type(state).__name__}")
    version = state.get("version")
    if version != LEARNED_STATE_VERSION:
        raise ValueError(f"learned state version {version!r}, this walkweigh reads "
                         f"{LEARNED_STATE_VERSION}")

    def number(v: object) -> bool:
        return isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)

    def numbers(name: str, lo: float, hi: float, per_item: int) -> list:
        raw = state.get(name, [])
        if not isinstance(raw, list):
            raise ValueError(f"learned state: {name} must be a list")
        out = []
        for item in raw:
            vals = item if per_item > 1 else [item]
            if (not isinstance(vals, list | tuple) or len(vals) != per_item
                    or not all(number(v) and lo <= v <= hi for v in vals)):
                raise ValueError(f"learned state: {name} holds {item!r}, not "
                                 f"{per_item} number(s) in [{lo:g}, {hi:g}]")
            out.append([float(v) for v in vals] if per_item > 1 else float(vals[0]))
        return out

    below = state.get("lone_below_kg", {})
    if not isinstance(below, dict) or not all(
            isinstance(k, str) and number(v) and v > 0 for k, v in below.items()):
        raise ValueError("learned state: lone_below_kg must map tags to weights > 0 kg")
    return {"version": LEARNED_STATE_VERSION,
            "read_phases": numbers("read_phases", 0.0, 1.5, 1),
            "lone_swing": numbers("lone_swing", 0.0, 1.0, 2),
            "lone_pace": numbers("lone_pace", 0.0, 1000.0, 1),
            "lone_below_kg": {k: float(v) for k, v in below.items()}}


def _two_cows(mine: list[Subsection], level: float | None) -> bool:
    """More than one cow's weight on the platform at some point of the section."""
    return level is not None and bool(mine) and max(x.mean_kg for x in mine) > 1.3 * level


#: A one-pair stage ("1") weighs less than this fraction of the cow (a pair carries about half).
_ONE_PAIR_MAX = 0.75
#: A stage of two cows' legs, one cow whole, weighs more than this times the heavier of them.
_TWO_COWS_MIN = 1.25
#: One pair of a cow's legs carries this share of her (front 0.5-0.6, hind the rest).
_PAIR_SHARE = (0.3, 0.7)
#: Another cow of the herd weighs at least this fraction of her and at most its inverse.
_HERD_SPAN = 0.6
#: Lone passes' pace ratios learned before a plateau is judged by them (see _two_walked): with
#: one, a pass learned as a lone cow's that was not (a merged section's, 0.13) set the bar; the
#: median of two halves its pull.
_PACE_MIN_N = 2


class Segmenter:
    """Streaming chapter-5 segmenter: samples and tag reads in, crossings out.

    Parameters
    ----------
    params : SegmenterParams
        Validated settings.
    reference_weight : callable
        ``tag -> kg or None``: the cow's previously measured weight (asked once per
        section when it is closed).
    trace : bool, default True
        Keep the detector trace for :meth:`drain_trace`. Without it the detector is computed
        only around the sections (the same values), so the empty platform costs it nothing.

    Notes
    -----
    Memory is bounded: samples before the oldest open section (minus the search pad) are
    dropped, and the trace queues keep at most ``trace_max_s``.  Counters of rejected
    input are public attributes: ``n_nonfinite``, ``n_gaps``, ``n_stray_tags``,
    ``n_late_tags``; ``n_bridged`` counts the samples filled in short holes
    (``max_bridge_s``).
    """

    def __init__(
        self,
        params: SegmenterParams,
        reference_weight: Callable[[str], float | None] = lambda tag: None,
        trace: bool = True,
    ) -> None:
        self.params = p = params
        self.trace = trace
        self.reference_weight = reference_weight
        self.cost = WholeCowCost(params)
        self._lf = window_samples(p.rate_hz, p.filter_window_s)
        self._ld = window_samples(p.rate_hz, p.detector_s)
        self._filt = ZeroFrequencyFilter(self._lf)
        self._det: SlidingDftMagnitude | MeanShiftDetector = self._new_detector()
        self._df, self._dd = self._filt.delay, self._det.delay
        # the detector runs on demand, per run of finite samples (see _detect)
        self._runs: list[_Run] = []
        self._det_back = self._det.block + self._ld
        self._hold = max(1, int(round(p.empty_hold_s * p.rate_hz)))
        self._guard = int(round(p.edge_guard_s * p.rate_hz))
        self._read_margin = int(round(p.read_step_on_margin_s * p.rate_hz))
        self._slow = int(round(p.slow_s * p.rate_hz))
        self._pad = 2 * self._ld + self._hold
        self._zero_sum = BlockWindowSum(max(1, int(round(p.zero_tau_s * p.rate_hz))))
        # empty samples wait this long before joining the zero (see _empty): a filter window
        # and an edge guard, the rise of a landing hoof's filtered load below the threshold
        self._zero_lag = self._lf + self._guard
        self._zero_pending = np.zeros(0)
        self._gap_ns = int(round(p.gap_s * 1e9))
        self._late_ns = int(round(p.tag_lateness_s * 1e9))
        self._early_ns = int(round(p.tag_early_s * 1e9))
        self._timeout_ns = int(round(p.section_timeout_s * 1e9))
        self._period_ns = int(round(1e9 / p.rate_hz))
        self._trace_max = int(p.trace_max_s * p.rate_hz)
        # sample store, global index i at array position i - _base (views into _buf)
        self._base = 0
        self._n = 0
        self._off = 0  # position of _base in the buffers
        self._buf_t = np.zeros(4096, np.int64)
        self._buf_x = np.full((3, 4096), np.nan)  # raw, filtered, detector
        self._view()
        self._last_t: int | None = None
        self._last_x = math.nan  # last raw value ingested, when finite
        self._run_active = False
        # non-finite samples after the last finite one, held while they may still be bridged
        self._held_t = np.zeros(0, np.int64)
        self._held_x = np.zeros(0)
        self._bridge_ns = int(round(p.max_bridge_s * 1e9))
        self._bridge_n = int(round(p.max_bridge_s * p.rate_hz))
        # occupancy state machine over aligned filtered samples
        self._occ_next = 0
        self._state = "unknown"  # "unknown" | "empty" | "occupied"
        self._below = 0
        self._zero = 0.0
        self._start_n = int(round(p.start_zero_s * p.rate_hz))  # 0: the zero starts at 0 kg
        self._episodes: list[_Episode] = []
        self._tags: list[tuple[int, str]] = []  # pending reads, sorted by time
        self._flushed = False
        self._published = 0
        self.n_unread = 0
        self._trace_next = 0
        self._trace: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []
        self._trace_len = 0
        self._transients: list[int] = []
        # per tag: her last lone pass's plateau far below her reference (see _unmatched_lone)
        self._lone_below_kg: dict[str, float] = {}
        # where the antenna reads, learned from episode leaders (see read_phase)
        self._phases: collections.deque[float] = collections.deque(maxlen=p.read_phase_n)
        # per alone stage learned from: (halves' difference, departure from the median)
        self._lone_swing: collections.deque[tuple[float, float]] = collections.deque(
            maxlen=max(1, p.swing_learn_n))
        # per lone pass on which the cow walked: her plateau's length over her front pair's
        # stage (see _two_walked)
        self._lone_pace: collections.deque[float] = collections.deque(maxlen=max(1, p.swing_learn_n))
        self.n_nonfinite = 0
        self.n_bridged = 0
        self.n_gaps = 0
        self.n_stray_tags = 0
        self.n_late_tags = 0
        self._tag_horizon_seen = -(2**62)

    # ----------------------------------------------------------------- input
    def add_samples(self, t_ns: np.ndarray, force_kg: np.ndarray) -> list[Crossing]:
        """Feed a batch of samples.

        Parameters
        ----------
        t_ns : numpy.ndarray, shape (n,), int64
            Sample timestamps, ns, increasing (a step > ``max_gap_s`` or backwards is a gap).
        force_kg : numpy.ndarray, shape (n,), float64
            Force in kg; NaN/inf samples are counted in ``n_nonfinite`` and act as gaps
            unless bridged (``max_bridge_s``).

        Returns
        -------
        list of Crossing
            Crossings whose sections could be closed, in publication order.

        Raises
        ------
        ValueError
            If the two arrays differ in length.
        """
        t = np.asarray(t_ns, dtype=np.int64).ravel()
        x = np.asarray(force_kg, dtype=np.float64).ravel()
        if t.size != x.size:
            raise ValueError(f"t_ns has {t.size} samples but force_kg has {x.size}")
        if self._flushed:
            raise ValueError("add_samples after flush()")
        if t.size:
            self.n_nonfinite += int(t.size - np.count_nonzero(np.isfinite(x)))
            t, x = self._bridge(t, x)
            if t.size:
                self._ingest(t, x)
        return self._advance()

    def add_tag(self, t_ns: int, tag: str) -> list[Crossing]:
        """Feed one tag read (its timestamp, ns, on the samples' clock).

        Returns
        -------
        list of Crossing
            Crossings that could be closed.
        """
        t = int(t_ns)
        if t < self._tag_horizon_seen:
            # arrived later than tag_lateness_s allows: its section may be closed already
            self.n_late_tags += 1
        bisect.insort(self._tags, (t, str(tag)))
        return self._advance()

    def flush(self) -> list[Crossing]:
        """End of input: close whatever is open and publish it.

        Returns
        -------
        list of Crossing
            The remaining crossings.
        """
        if not self._flushed:
            if self._held_t.size:  # a hole at the end of input is not bridged
                held_t, held_x = self._held_t, self._held_x
                self._held_t, self._held_x = held_t[:0], held_x[:0]
                self._ingest(held_t, held_x)
            self._end_run()
            self._flushed = True
        out = self._advance()
        return out

    def counts(self) -> dict[str, int]:
        """Counts of rejected and repaired input, by their health-counter names."""
        return {"samples_not_finite": self.n_nonfinite, "samples_bridged": self.n_bridged,
                "gaps": self.n_gaps, "stray_tags": self.n_stray_tags,
                "late_tags": self.n_late_tags, "unread_cows": self.n_unread}

    def drain_trace(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Return (and forget) the detector trace computed since the last call.

        Returns
        -------
        t_ns : numpy.ndarray, shape (m,), int64
            Sample times, ns (aligned: the value describes the signal at that time).
        filtered_kg : numpy.ndarray, shape (m,), float64
            §5.1 filtered force minus the tracked zero, kg (NaN near gaps).
        detector : numpy.ndarray, shape (m,), float64
            ``|X(1)| / L`` of the filtered force, kg (NaN near gaps / in warm-up).
        """
        tr, self._trace, self._trace_len = self._trace, [], 0
        if not tr:
            return np.zeros(0, np.int64), np.zeros(0), np.zeros(0)
        return (np.concatenate([r[0] for r in tr]), np.concatenate([r[1] for r in tr]),
                np.concatenate([r[2] for r in tr]))

    def drain_transients(self) -> np.ndarray:
        """Return (and forget) the times of transients used by sections published since.

        Returns
        -------
        numpy.ndarray, shape (k,), int64
            Transient times, ns.
        """
        out, self._transients = np.array(self._transients, dtype=np.int64), []
        return out

    # ------------------------------------------------------------ per sample
    def _end_run(self) -> None:
        self._run_active = False

    def _view(self) -> None:
        """Point ``_t``, ``_raw``, ``_f``, ``_d`` at the stored samples ``[_base, _n)``."""
        a, b = self._off, self._off + self._n - self._base
        self._t = self._buf_t[a:b]
        self._raw, self._f, self._d = self._buf_x[0, a:b], self._buf_x[1, a:b], self._buf_x[2, a:b]

    def _append(self, t: np.ndarray, x: np.ndarray) -> None:
        """Store new samples (filtered and detector values NaN until computed)."""
        n, kept = t.size, self._n - self._base
        if self._off + kept + n > self._buf_t.size:
            cap = max(self._buf_t.size, 2 * (kept + n))
            buf_t, buf_x = np.zeros(cap, np.int64), np.full((3, cap), np.nan)
            buf_t[:kept] = self._buf_t[self._off:self._off + kept]
            buf_x[:, :kept] = self._buf_x[:, self._off:self._off + kept]
            self._buf_t, self._buf_x, self._off = buf_t, buf_x, 0
        a = self._off + kept
        self._buf_t[a:a + n] = t
        self._buf_x[0, a:a + n] = np.where(np.isfinite(x), x, np.nan)
        self._buf_x[1:, a:a + n] = np.nan
        self._n += n
        self._view()

    def _bridge(self, t: np.ndarray, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The samples to ingest, with holes up to ``max_bridge_s`` filled.

        A hole is a timestamp step longer than a gap (missing samples: filled with NaN samples
        at even times) and runs of NaN samples.  A run of NaN samples between two finite
        samples, with no gap or backward step inside, lasting at most ``max_bridge_s`` (at
        most that many sample periods) is replaced by the straight line between them.  A run
        at the end of the batch that may still be bridged is held back until the next batch
        (or :meth:`flush`), so any chunking gives the same samples.
        """
        if self._held_t.size:
            t, x = np.concatenate((self._held_t, t)), np.concatenate((self._held_x, x))
            self._held_t, self._held_x = t[:0], x[:0]
        if not self._bridge_n:
            return t, x
        # the last ingested sample leads, as the left end of a hole at the batch start
        t0 = self._last_t if self._last_t is not None else int(t[0]) - 2 * self._bridge_ns - 1
        x0 = self._last_x if self._run_active else math.nan
        tt, xx = np.concatenate(([t0], t)), np.concatenate(([x0], x))
        step = np.diff(tt)
        hole = (step > self._gap_ns) & (step <= self._bridge_ns)
        if hole.any():
            k = np.where(hole, np.maximum(np.rint(step / self._period_ns).astype(np.int64) - 1,
                                          1), 0)
            pos = np.arange(1, tt.size) + np.cumsum(k)  # new positions of samples 1..
            nt = np.empty(tt.size + int(k.sum()), np.int64)
            nx = np.full(nt.size, np.nan)
            nt[0], nx[0] = tt[0], xx[0]
            nt[pos], nx[pos] = tt[1:], xx[1:]
            new = np.ones(nt.size, bool)
            new[0], new[pos] = False, False
            q = np.flatnonzero(new)
            i = np.searchsorted(pos, q)  # the sample each inserted one precedes
            before = np.where(i > 0, pos[np.maximum(i - 1, 0)], 0)
            frac = (q - before) / (pos[i] - before)
            nt[q] = nt[before] + np.rint(frac * (nt[pos[i]] - nt[before])).astype(np.int64)
            tt, xx = nt, nx
        brk = np.diff(tt)
        brk = (brk > self._gap_ns) | (brk <= 0)  # brk[j]: between samples j and j + 1
        fin = np.isfinite(xx)
        edges = np.flatnonzero(np.diff(np.concatenate(([1], fin.view(np.int8), [1]))))
        a, b = edges[::2], edges[1::2]  # non-finite runs [a, b)
        nbrk = np.concatenate(([0], np.cumsum(brk)))  # breaks before sample j
        # bridged: a finite sample before, at most _bridge_n long, no break from a - 1 to b
        # (to the batch end for a run that reaches it: held, it may still be bridged)
        span = ((a > 0) & (b - a <= self._bridge_n)
                & (nbrk[np.minimum(b, tt.size - 1)] - nbrk[np.maximum(a - 1, 0)] == 0))
        fill, tail = span & (b < tt.size), span & (b == tt.size)
        for lo, hi in zip(a[fill].tolist(), b[fill].tolist(), strict=True):
            xx[lo:hi] = np.interp(tt[lo:hi], (tt[lo - 1], tt[hi]), (xx[lo - 1], xx[hi]))
            self.n_bridged += hi - lo
        end = tt.size
        if tail.any():
            end = int(a[tail][0])
            self._held_t, self._held_x = tt[end:].copy(), xx[end:].copy()
        return tt[1:end], xx[1:end]

    def _ingest(self, t: np.ndarray, x: np.ndarray) -> None:
        """Per-sample work of a chunk: gaps, the §5.1 filter, the Fig. 5.4 detector.

        A sample after a gap (a time step longer than ``max_gap_s``, or not forward) or after a
        non-finite sample starts a new run: the filters restart their windows.  The same as
        feeding the samples one by one, for any chunking.
        """
        n, i0 = t.size, self._n
        self._append(t, x)
        finite = np.isfinite(x)
        brk = np.zeros(n, bool)
        if self._last_t is not None:
            brk[0] = t[0] - self._last_t > self._gap_ns or t[0] <= self._last_t
        dt = np.diff(t)
        brk[1:] = (dt > self._gap_ns) | (dt <= 0)
        active_before = np.empty(n, bool)
        active_before[0] = self._run_active
        active_before[1:] = finite[:-1]
        self.n_gaps += int(np.count_nonzero(brk & active_before))
        self._last_t = int(t[-1])
        if finite[-1]:
            self._last_x = float(x[-1])
        # runs of finite samples; a run starts after a break or after a non-finite sample
        starts = finite & (brk | ~active_before)
        edges = np.flatnonzero(np.diff(np.concatenate(([0], finite.view(np.int8), [0]))))
        for a, b in zip(edges[::2].tolist(), edges[1::2].tolist(), strict=True):
            cuts = (a + np.flatnonzero(starts[a:b])).tolist()
            if not cuts or cuts[0] != a:
                cuts.insert(0, a)  # continues the run of the previous chunk
            for k, c0 in enumerate(cuts):
                if starts[c0]:
                    self._filt.reset()
                    self._runs.append(_Run(self._new_detector()))
                self._filter_run(i0 + c0, x[c0 : cuts[k + 1] if k + 1 < len(cuts) else b])
        self._run_active = bool(finite[-1])

    def _filter_run(self, i0: int, x: np.ndarray) -> None:
        """Filter and detect samples ``i0 ..`` of one run (the filters' state continues)."""
        seen = self._filt.count
        y = self._filt.update(x)
        full = seen + np.arange(x.size) >= self._lf - 1
        if not full[-1]:
            return
        k = int(np.argmax(full))
        y = y[k:]
        a = i0 + k - self._df
        self._f[a - self._base : a - self._base + y.size] = y
        run = self._runs[-1]
        if run.r0 is None:
            run.r0 = a
        run.f_end = a + y.size

    def _new_detector(self) -> SlidingDftMagnitude | MeanShiftDetector:
        p = self.params
        return SlidingDftMagnitude(self._ld) if p.search == "dft" else MeanShiftDetector(self._ld)

    def _detect(self, lo: int, hi: int) -> None:
        """Make the detector values of aligned samples ``[lo, hi)`` known (where they exist).

        The detector's input is the filtered load of its run from the run's first full filter
        window on; input ``q`` of a run gives the value of aligned sample ``r0 + q - delay``.
        What follows the values computed so far continues the run's detector; a stretch anywhere
        else is computed by a fresh detector that jumps to a block start at least ``L`` inputs
        before it, which gives exactly the values of the uninterrupted detector
        (:meth:`SlidingDftMagnitude.jump`). So a value does not depend on what was asked
        before, and the empty platform between milkings costs the detector nothing unless the
        trace is wanted.
        """
        dd, L = self._dd, self._ld
        for run in reversed(self._runs):
            if run.r0 is None:
                continue
            if run.f_end - dd <= lo:
                break  # this run, and those before it, end before lo
            q_lo = max(0, lo + dd - run.r0)
            q_hi = min(run.f_end - run.r0, hi + dd - run.r0)
            for m0, m1 in run.missing(q_lo, q_hi):
                if m0 == run.q_next:
                    det, start = run.det, m0
                    run.q_next = m1
                else:
                    det = self._new_detector()
                    start = max(0, (m0 - L) // det.block * det.block)
                    if start:
                        det.jump(start)
                y = self._f[run.r0 + start - self._base : run.r0 + m1 - self._base]
                dv = det.update(y)[m0 - start :]
                ok = np.flatnonzero(~np.isnan(dv))  # NaN: warm-up, before the run's start
                self._d[run.r0 - dd - self._base + m0 + ok] = dv[ok]
                run.add_done(m0, m1)
            if run.r0 - dd <= lo:
                break

    def _occ_frontier(self) -> int:
        """Aligned indices below this have final filtered values."""
        return self._n if self._flushed else self._n - self._df

    def _det_frontier(self) -> int:
        return self._n if self._flushed else self._n - self._df - self._dd

    def _time(self, i: int) -> int:
        i = min(max(i, self._base), self._n - 1)
        return int(self._t[i - self._base])

    def _index_at(self, t: int) -> int:
        """First stored sample with time >= t (global index)."""
        return self._base + int(np.searchsorted(self._t, t, side="left"))

    def _run_occupancy(self) -> None:
        """Episodes from the aligned filtered load: empty -> occupied -> empty (vectorised).

        Occupied from the first sample ``empty_threshold_kg`` or more above the zero; empty
        again after ``empty_hold_s`` below it (the episode ends where that stretch began); a
        NaN (gap) ends an episode.  The automatic zero is updated by empty samples only
        (see ``_empty``).
        """
        thr = self.params.empty_threshold_kg
        stop = self._occ_frontier()
        if self._start_n and not self._start_zero(stop):
            return
        while self._occ_next < stop:
            j = self._occ_next
            f = self._f[j - self._base : stop - self._base]
            nan = np.isnan(f)
            m = int(np.argmax(nan)) if nan.any() else f.size
            ep = self._episodes[-1] if self._episodes and self._episodes[-1].end is None else None
            if m == 0:
                self._zero_pending = np.zeros(0)  # a gap: what waited joins no zero
                if ep is not None:
                    ep.end, ep.right = j, ("flush" if self._flushed and j >= self._n - self._df
                                           else "gap")
                self._state, self._below = "unknown", 0
                self._occ_next = j + 1
            elif self._state == "occupied":
                assert ep is not None
                self._occ_next = j + self._occupied(ep, j, f[:m] - self._zero, thr)
            else:
                self._occ_next = j + self._empty(j, f[:m], thr)
        if self._flushed:
            ep = self._episodes[-1] if self._episodes and self._episodes[-1].end is None else None
            if ep is not None:
                ep.end, ep.right = self._n, "flush"

    def _start_zero(self, stop: int) -> bool:
        """Set the starting zero from the first ``start_zero_s`` (see ``SegmenterParams``).

        False while that stretch is not all in yet: occupancy waits, so every chunking gives
        the same zero. The stretch begins at the first filtered sample; a gap within it leaves
        the zero at 0 kg.
        """
        f = self._f[self._occ_next - self._base : stop - self._base]
        fin = np.flatnonzero(np.isfinite(f))
        if not fin.size or fin[0] + self._start_n > f.size:
            if not self._flushed:
                return False
        else:
            w = f[fin[0] : fin[0] + self._start_n]
            if (np.isfinite(w).all()
                    and float(np.ptp(w)) <= 0.5 * self.params.empty_threshold_kg):
                self._zero = float(np.median(w))
        self._start_n = 0
        return True

    def _occupied(self, ep: _Episode, j: int, g: np.ndarray, thr: float) -> int:
        """Consume occupied samples until the platform has been empty ``empty_hold_s``."""
        below = g < thr
        pos = np.arange(g.size)
        last_above = np.maximum.accumulate(np.where(below, -1, pos))
        run = np.where(last_above >= 0, pos - last_above, pos + 1 + self._below)
        hit = run >= self._hold
        if hit.any():
            k = int(np.argmax(hit))
            ep.end, ep.right = j + k - self._hold + 1, "empty"
            self._state, self._below = "empty", 0
            return k + 1
        self._below = int(run[-1])
        return g.size

    def _empty(self, j: int, f: np.ndarray, thr: float) -> int:
        """Consume empty samples (tracking the zero) until a load comes on; open its episode.

        A sample joins the zero only once ``_zero_lag`` more samples below the threshold have
        followed it: the filtered load of a hoof landing rises for a filter window and more
        before it reaches ``empty_threshold_kg``, and those samples are load, not zero (over
        the zero's window they would read every weight about half a kilogram light).
        """
        g = np.concatenate((self._zero_pending, f))
        P, n, G = self._zero_pending.size, f.size, self._zero_lag
        trial = self._zero_sum.copy()
        seen = trial.count
        m = max(0, P + n - G)  # samples of g that may join the zero by the end of f
        zeros = trial.update(g[:m]) / trial.counts(seen, m) if m else np.zeros(0)
        # each sample f[i] is judged by the zero of the samples before it that had joined it,
        # g[: P + i - G]; before any joined, by the zero kept so far
        idx = np.arange(n) + P - G - 1
        before = np.full(n, self._zero)
        if m:
            before[idx >= 0] = zeros[idx[idx >= 0]]
        on = f - before >= thr
        if not on.any():
            self._zero_sum, self._state = trial, "empty"
            if m:
                self._zero = float(zeros[-1])
            self._zero_pending = g[m:].copy()
            return f.size
        k = int(np.argmax(on))
        keep = max(0, P + k - G)  # what had joined the zero when the load came on
        if keep:
            self._zero_sum.update(g[:keep])
            self._zero = float(zeros[keep - 1])
        self._zero_pending = np.zeros(0)
        if k:
            self._state = "empty"
        left = "empty" if self._state == "empty" else "gap"
        self._episodes.append(_Episode(start=j + k, left=left, zero_kg=self._zero,
                                       sec_start=j + k, sec_cut=j + k, sec_t_ns=self._time(j + k),
                                       sec_left=left))
        self._state, self._below = "occupied", 0
        return k + 1

    # ------------------------------------------------------------ decisions
    def _tag_horizon(self) -> int:
        if self._flushed:
            return 2**62
        if self._last_t is None:
            return -(2**62)
        return self._last_t - self._late_ns

    def _assign_tags(self) -> None:
        horizon = self._tag_horizon()
        self._tag_horizon_seen = max(self._tag_horizon_seen, horizon)
        occ = self._occ_next if self._start_n else self._occ_frontier()  # see _start_zero
        occ_t = self._time(occ - 1) if self._n and occ > self._base else -(2**62)
        while self._tags:
            t, tag = self._tags[0]
            if t > horizon or (not self._flushed and t + self._early_ns > occ_t):
                return
            self._tags.pop(0)
            ep = self._episode_for(t)
            if ep is None:
                self.n_stray_tags += 1
                continue
            if tag in ep.tags_seen:
                continue  # repeated read of a cow already on the platform: one crossing
            ep.tags_seen.add(tag)
            ep.n_reads += 1
            if ep.n_reads == 1 and not ep.boundaries and ep.sec_tag is None:
                ep.sec_tag, ep.sec_source = tag, "read"
                ep.sec_read = max(self._index_at(t), ep.start)
            else:
                ep.boundaries.append((max(self._index_at(t), ep.sec_start + 1), t, tag))

    def _episode_for(self, t: int) -> _Episode | None:
        for ep in self._episodes:
            t0 = self._time(ep.start)
            t1 = self._time(ep.end) if ep.end is not None else 2**62
            if t0 - self._early_ns <= t < t1:
                return ep
        return None

    def _advance(self) -> list[Crossing]:
        self._run_occupancy()
        self._assign_tags()
        self._emit_trace()
        out: list[Crossing] = []
        horizon = self._tag_horizon()
        det_front = self._det_frontier()
        occ_front = self._occ_frontier()
        while self._episodes:
            ep = self._episodes[0]
            progressed = False
            if ep.boundaries:
                b, t_b, tag = ep.boundaries[0]
                if self._flushed or (det_front >= b + self._pad
                                     and (ep.end is not None or occ_front >= b + self._pad)):
                    cs, ep.sec_cut = self._close(ep, b, "tag")
                    out += cs
                    ep.boundaries.pop(0)
                    ep.sec_start, ep.sec_t_ns, ep.sec_left = b, t_b, "tag"
                    # the read-to-read gap shows the crowd's spacing behind a cow that stood
                    # alone: one that never did was followed more tightly (_read_gap_rel)
                    ep.prev_read, ep.prev_alone = ep.sec_read, ep.sec_alone_seen
                    ep.sec_read = b
                    ep.sec_tag, ep.sec_source = tag, "read"
                    progressed = True
            elif ep.end is not None:
                if self._flushed or (horizon >= self._time(ep.end) and det_front >= ep.end
                                     + self._pad):
                    out += self._close(ep, ep.end, ep.right or "empty")[0]
                    self._episodes.pop(0)
                    progressed = True
            if not progressed and not ep.boundaries and (ep.end is None or not self._flushed):
                t_to = ep.sec_t_ns + self._timeout_ns
                b = self._index_at(t_to)
                if (horizon >= t_to and (ep.end is None or b < ep.end) and b < self._n
                        and det_front >= b + self._pad and occ_front >= b + self._pad):
                    cs, ep.sec_cut = self._close(ep, b, "timeout")
                    out += cs
                    ep.sec_start, ep.sec_t_ns, ep.sec_left = b, self._time(b), "timeout"
                    ep.prev_read = ep.sec_read = None
                    progressed = True
            if not progressed:
                break
        self._trim()
        return out

    def _emit_trace(self) -> None:
        stop = self._det_frontier()
        j0 = max(self._trace_next, self._base)
        if not self.trace:
            self._trace_next = max(self._trace_next, stop)
            return
        if self._start_n:
            return  # the zero the trace is drawn from is not known yet
        if stop > j0:
            self._detect(j0, stop)
            sl = slice(j0 - self._base, stop - self._base)
            zero = np.full(stop - j0, self._zero)
            for ep in self._episodes:
                a, b = max(ep.start, j0), min(stop if ep.end is None else ep.end, stop)
                if a < b:
                    zero[a - j0 : b - j0] = ep.zero_kg
            self._trace.append((self._t[sl].copy(), self._f[sl] - zero, self._d[sl].copy()))
            self._trace_len += stop - j0
        self._trace_next = max(self._trace_next, stop)
        while self._trace_len > self._trace_max:
            excess = self._trace_len - self._trace_max
            t, f, d = self._trace[0]
            if t.size <= excess:
                self._trace.pop(0)
                self._trace_len -= t.size
            else:
                self._trace[0] = (t[excess:], f[excess:], d[excess:])
                self._trace_len -= excess
        if len(self._transients) > self._trace_max:
            del self._transients[: len(self._transients) - self._trace_max]

    def _zero_at(self, j: int) -> float:
        for ep in self._episodes:
            if ep.start <= j and (ep.end is None or j < ep.end):
                return ep.zero_kg
        return self._zero

    def _trim(self) -> None:
        keep = min((min(ep.sec_start, ep.sec_cut) for ep in self._episodes),
                   default=self._occ_next)
        # a fresh detector starts up to a block and a window before the stretch it computes
        keep = min(keep, self._occ_next, self._trace_next) - self._pad - 1 - self._det_back
        if self._tags:
            keep = min(keep, self._index_at(self._tags[0][0] - self._early_ns) - self._pad - 1)
        drop = keep - self._base
        if drop > 4096:
            self._base += drop
            self._off += drop
            self._view()
            self._runs = [r for r in self._runs if r.r0 is None or r.f_end > self._base] or self._runs[-1:]
            for r in self._runs:  # what was computed before the kept samples is not asked again
                if r.r0 is not None:
                    r.done = [d for d in r.done if r.r0 + d[1] > self._base] or r.done[-1:]

    # ---------------------------------------------------------- analysis
    def _decide(self, ep: _Episode, b: int, right_kind: str, ref: float | None,
                read_at: int | None, merge: bool, swing: bool = False,
                levels: bool = False) -> tuple:
        """The choice of ``_close`` (no side effects).

        ``merge=False`` keeps the pieces between transients apart, ``swing`` also cuts where
        the swing changes, and ``levels`` (with ``swing``) where the slow mean shifts by
        ``plateau_tol_rel`` of the level (see ``_subsections``).
        Returns ``(chosen, reason, mine, crowded, b_cut, plateau_s, peaks)``.
        """
        a = ep.sec_start
        lo = max(ep.start, min(a, ep.sec_cut) - self._pad)
        hi = min(ep.end if ep.end is not None else self._n, b + self._pad, self._n)
        lo_kind = ep.left if lo == ep.start else "clip"
        hi_kind = (ep.right or "clip") if ep.end is not None and hi == ep.end else "clip"
        forced = [ep.sec_cut] if lo < ep.sec_cut < hi and ep.sec_cut != ep.start else []
        subs, peaks, level = self._subsections(ep, lo, hi, lo_kind, hi_kind, forced, merge, swing,
                                               levels)
        # The next cow's tag is read some time after she stepped on (the antenna sits
        # mid-platform, the tag is on her ear), so the read is not where this cow's stretch
        # ends: that is the next cow's step-on, the last transient before the read across
        # which the load rises by a pair of legs (gait swings, averaged over a detector
        # window, rise far less; the departing cow's legs only make it fall).  Cutting
        # there keeps the "1+1" stage, which can weigh like this cow, out of her section.
        b_cut = b
        hind_on: int | None = None  # the last rise before the read that was her own hind-on
        near = self._read_near_step_on()
        if near and read_at is not None:
            # an antenna that reads as a cow steps on: the next cow stepped on shortly before
            # her read, within read_near_step_on of her step-on-to-hind-on time (less than
            # the read-to-read gap) and the reader's latency; an earlier rise is this cow's
            # own hind-on
            earliest = (b - int(round(self.params.read_near_step_on * (b - read_at)))
                        - self._read_margin)
        else:
            earliest = ep.sec_cut
        if right_kind == "tag":
            # Her own hind-on is a rise of the same size, and the next cow's step-on can hide
            # behind this cow's front legs leaving at the same moment; so a rise only counts
            # as the next step-on if this cow still has an acceptable plateau before it, and
            # is not followed by a stiller one that weighs like her (see _own_hind_on).
            for k in reversed(peaks):
                if not (ep.sec_cut < k <= b
                        and self._rise(ep, k, lo, hi) >= self.params.step_on_rel * level):
                    continue
                before = [sub for sub in subs
                          if ep.sec_cut <= (sub.start + sub.end) // 2 and sub.end <= k]
                if read_at is not None:
                    # judged as the choice will judge them: not alone before her own read
                    before = [self._clip_core(ep, sub, read_at + self._guard) for sub in before]
                good = [sub for sub in before if self.cost.judge(sub, ref)[0]]
                if good and k >= earliest and not (
                        ref is not None and self._own_hind_on(ep, k, peaks, b, ref, good)
                ) and not self._hind_on_by_phase(ep, k, read_at, b):
                    b_cut = k
                    break
                if hind_on is None:
                    hind_on = k
        b_mine = b_cut  # her stretch ends here
        if right_kind == "tag" and b_cut == b and ep.crowd and near:
            # no rise shows the next cow's step-on (her front legs left as the next cow's
            # stepped on, and "1+1" weighs like one cow), but this antenna reads a tag as its
            # cow steps on (read_phase): the next cow's read marks it, up to the reader's
            # latency. The next section still starts at the read (moved earlier, its first
            # stage, the "1+1", would last longer and could pass for her "2").
            b_mine = max(ep.sec_cut + 1, b - self._read_margin)
            hind_on = None
        if b_mine != b:
            # the two step-ons bound this cow's stretch: no subsection may straddle them
            subs, _, _ = self._subsections(ep, lo, hi, lo_kind, hi_kind, [*forced, b_mine],
                                           merge, swing, levels)
        mine = [s for s in subs if ep.sec_cut <= (s.start + s.end) // 2 < b_mine]
        first_on = (ref is not None and read_at is not None and not near
                    and self._first_on(ep, mine, ref, read_at))
        if read_at is not None:
            # the antenna is near mid-platform and the hind hooves are a body length behind
            # the ear: when her tag is read her hind legs are not on yet, so she cannot be
            # alone with four legs before the read -- in the first section of an episode too,
            # where a cow whose read was missed may have stood alone before her
            mine = [self._clip_core(ep, sub, read_at + self._guard) for sub in mine]
        crowded = ep.crowd
        chosen, reason = self._choose(mine, ref, crowded, follows=ep.sec_left == "tag",
                                      stillness=self._stillest if swing else None,
                                      first_on=first_on)
        unseen_step_on = crowded and b_cut == b and hind_on is not None
        if chosen is None and unseen_step_on and ref is not None:
            chosen, reason = self._after_hind_on(ep, mine, hind_on, a if read_at is None else read_at,
                                                 b, ref, reason)
        # "long" is about how long she stood alone, before a crowd trims what is kept
        plateau_s = (chosen.core_end - chosen.core_start) / self.params.rate_hz if chosen else 0.0
        plateau = None  # her crowded plateau, when only its right end is kept
        # stood still: long and steady (a walking span that merged her "2" with a neighbour's
        # swings by a pair of legs' gait); her plateau's start is then judged, not the clip's
        stood_from = (chosen.core_start if chosen is not None and plateau_s > self.params.long_crossing_s
                      and chosen.std_kg <= self.params.plateau_tol_rel * abs(chosen.mean_kg) else None)
        leader = ep.sec_cut == ep.start and ep.left == "empty"
        if chosen is not None and unseen_step_on:
            # the next cow's step-on was not seen (it coincided with this cow's front legs
            # leaving), so the right end may hold the "1+1" stage; only a leader, whose
            # left end is her own hind-on, can still be weighed: on her first stretch
            if leader or chosen.start == hind_on:
                last = chosen.core_start + self._crowd_len()
                if last < chosen.core_end:
                    chosen = self._recore(ep, replace(chosen, core_end=last))
                reason += ("; next cow's step-on not seen: kept on the leftmost "
                           "min_alone_s-long stretch after her own hind-on")
            else:
                chosen, reason = None, (reason + "; but the next cow's step-on was not seen "
                                        "and the previous cow's overlap may precede: both "
                                        "ends are uncertain, not weighed")
        elif chosen is not None and crowded:
            # A crowd leaves the previous cow's overlap stages ("1+1", "1+2") at the left
            # end of a plateau when they weigh alike; the right end, cut by the next cow's
            # step-on, is reliable.  §5.2: "2" comes last, so keep only the rightmost
            # stretch, bounded by a transient, that still lasts min_alone_s.
            # Transients inside the plateau do not show where the overlap ends (gait swings
            # make as many), so only the last min_alone_s, less the edge guard at both
            # ends, is trusted.
            first = chosen.core_end - self._crowd_len()
            mid = (self._between_reads(chosen, ep.sec_read, b)
                   if right_kind == "tag" and chosen.end > b else None)
            if mid is not None:
                # how long she stood alone is not known (the plateau holds the neighbours'
                # "1+1" on both sides): not "long", and judged on the stretch kept
                chosen, stood_from = self._recore(ep, mid), None
                plateau_s = (chosen.core_end - chosen.core_start) / self.params.rate_hz
                reason += ("; it runs past the next cow's read with no transient between "
                           "(neither end of her alone stage seen): the min_alone_s-long "
                           "stretch centred between her read and the next cow's kept")
            elif right_kind == "tag" and chosen.end > b:
                # the rule trusts the right end, but no transient separates it from the
                # next cow's read, when she is on for sure: the end of "2" was not seen
                chosen, reason = None, (reason + "; but it runs past the next cow's read "
                                        "with no transient between: its right end is not "
                                        "the end of her alone stage, not weighed")
            elif chosen.end - chosen.core_end > self.cost.min_len:
                # the rule trusts the right end because a transient makes it, but the core
                # stops well before that transient: what lies between is not a leg-by-leg
                # transition (those last less than min_alone_s) but a stage at another
                # level that no transient marked, so the core's end is not her "2"'s end
                chosen, reason = None, (reason + f"; but its plateau ends "
                                        f"{(chosen.end - chosen.core_end) / self.params.rate_hz:.2f} s "
                                        "before the transient that bounds it (> min_alone_s): "
                                        "a stage no transient marked, not weighed")
            elif first > chosen.core_start and swing:
                # a swing change is located to within its window, at either end, and a
                # still stage can follow hers at a slow walk with no change at all: keep
                # the middle, the part farthest from both uncertain ends
                keep = chosen.core_end - first
                s0 = (chosen.core_start + chosen.core_end - keep) // 2
                chosen = self._recore(ep, replace(chosen, core_start=s0, core_end=s0 + keep))
                reason += "; crowded: only the middle min_alone_s-long stretch kept"
            elif first > chosen.core_start:
                plateau = chosen
                chosen = self._clip_core(ep, chosen, first)
                reason += "; crowded: only the rightmost min_alone_s-long stretch kept"
        if chosen is not None:
            chosen, reason = self._verify(ep, chosen, a, b, right_kind, ref, reason,
                                          step_on_seen=b_mine != b,
                                          stood_from=stood_from,
                                          shared=crowded or _two_cows(mine, ref))
        if chosen is not None and plateau is not None:
            # whether she is weighed was judged on the crowd's stretch; what is weighed can
            # be longer (see _crowd_right)
            longer = self._crowd_right(ep, plateau)
            if longer is not None:
                chosen = longer
                kept_s = (chosen.core_end - chosen.core_start) / self.params.rate_hz
                reason += f", then the rightmost {kept_s:.1f} s weighed (one stage)"
        return chosen, reason, mine, crowded, b_cut, plateau_s, peaks

    def _still_stage(self, ep: _Episode, b: int, right_kind: str, ref: float,
                     read_at: int | None, d: tuple) -> tuple | None:
        """Her "2" in a crowd as the one still stretch that weighs like her; ``None``: refused.

        The last look at a crowded section every rule above refused (``d``). At a slow walk
        the legs step on and off one by one, the overlap stages around her "2" (thesis §5.2:
        "1+1", "1+2", "2+1") can weigh like her, and neither the transients nor the swing
        cuts bound it. Yet while she stands alone on four legs a lifted hoof moves its load
        to her other hooves on the platform, while a cow straddling an edge moves it between
        platform and ground (see ``swing_shift_curve``); the load is still in her "2" only.
        So, from her read to the section's end:

        - the ``min_alone_s`` window whose mean weighs within ``weight_tol_rel`` of ``ref``
          and whose standard deviation ``s`` is least (at least ``swing_floor_rel`` of
          ``ref``: below, the ratio of two still windows is noise) seeds the stage;
        - the stage grows over the neighbouring windows that swing at most
          ``sqrt(swing_ratio) * s`` (half-way, on a log scale, to the ratio that tells two
          stages apart);
        - every other window weighing like her, outside the stage, must swing at least
          ``swing_ratio * s`` (a "1+1" can be as still at a slow walk, and then which one is
          her "2" is not known: refused);
        - the stage less ``edge_guard_s`` at each end must stay within ``plateau_tol_rel``
          of its median (one stage, no leg stepping on or off in it).

        Its middle ``min_alone_s - 2 * edge_guard_s`` is kept, as for the swing cuts (where a
        stage ends is only known to within a window), and passes the last checks of
        ``_verify`` as a crowd's stretch whose right end no transient marks.
        Returns the decision as ``_decide`` does.
        """
        p = self.params
        n, g = self.cost.min_len, self._guard
        lo = ep.sec_cut if read_at is None else max(ep.sec_cut, read_at + g)
        if b - lo < n:
            return None
        f = np.array(self._f[lo - self._base : b - self._base]) - ep.zero_kg
        if not np.isfinite(f).all():
            return None
        sd = window_std(f, n)
        c = np.concatenate(([0.0], np.cumsum(f)))
        mean = (c[n:] - c[:-n]) / n
        like = np.abs(mean - ref) <= p.weight_tol_rel * ref
        if not like.any():
            return None
        i = int(np.argmin(np.where(like, sd, np.inf)))
        still = max(float(sd[i]), p.swing_floor_rel * ref)
        grow = math.sqrt(p.swing_ratio) * still
        j0 = j1 = i
        while j0 > 0 and sd[j0 - 1] <= grow:
            j0 -= 1
        while j1 + 1 < sd.size and sd[j1 + 1] <= grow:
            j1 += 1
        others = like.copy()
        others[max(0, j0 - n + 1) : j1 + n] = False  # windows that overlap the stage
        if others.any() and float(sd[others].min()) < p.swing_ratio * still:
            return None
        s0, s1 = lo + j0 + g, lo + j1 + n - g
        keep = self._crowd_len()
        if s1 - s0 < keep:
            return None
        stage = Subsection(start=s0, end=s1, left="clip", right="clip", mean_kg=math.nan,
                           std_kg=math.nan, core_start=s0, core_end=s1)
        if not self._flat(ep, stage):
            return None
        m0 = (s0 + s1 - keep) // 2
        sub = self._recore(ep, replace(stage, start=m0, end=m0 + keep, core_start=m0,
                                       core_end=m0 + keep))
        reason = (f"{d[1]}; still stage: over {(s1 - s0) / p.rate_hz:.2f} s the load weighs "
                  f"like her and swings {still:.1f} kg, every other stretch that weighs like "
                  f"her >= {p.swing_ratio:g} x more; its middle min_alone_s-long stretch kept")
        chosen, reason = self._verify(ep, sub, ep.sec_start, b, right_kind, ref, reason,
                                      shared=True)
        if chosen is None:
            return None
        return (chosen, reason, d[2], True, d[4], (j1 + n - j0) / p.rate_hz, d[6])

    def _unmatched_lone(self, ep: _Episode, b: int, right_kind: str, ref: float,
                        read_at: int | None, d: tuple) -> tuple | None:
        """A lone pass none of whose plateaus matches her reference: is the reference wrong?

        Her reference is the median of her latest good weighings. With the 10 % rule, a
        reference far off would refuse her on every pass, and it could never mend. Her plateau
        judged as with no reference (the highest long plateau, not a pair of legs) is then
        published, with the reason, if the load shows no second cow and:

        - it weighs more than twice ``weight_tol_rel`` above the reference: a pair of legs
          never weighs more than the cow, so the reference is too low (her front legs weighed
          as her before she had a reference, a typing error in the herd file). Just beyond
          ``weight_tol_rel`` is not enough: with a good reference, a plateau that heavy is
          more likely a heavier cow that followed her unread;
        - it weighs more than ``weight_tol_rel`` below the reference and her last lone pass
          did too, within ``plateau_split_rel`` of it: she lost weight (calving: 8-12 % in a
          day). Once is not enough: standing on her front legs before backing off, a cow
          weighs 0.55-0.8 of herself on them. The first pass so is remembered (in this
          segmenter; :meth:`learned_state` carries it over a restart).

        Returns the decision to publish, or ``None`` to keep ``d`` (refused).
        """
        p = self.params
        tag = ep.sec_tag
        d2 = self._decide(ep, b, right_kind, None, read_at, merge=True)
        chosen = d2[0]
        if chosen is None or d2[3] or _two_cows(d2[2], chosen.mean_kg) or tag is None:
            return None
        kg = chosen.mean_kg
        if kg > ref * (1 + 2 * p.weight_tol_rel):
            why = "a low reference"
        elif kg < ref * (1 - p.weight_tol_rel):
            last = self._lone_below_kg.get(tag)
            self._lone_below_kg[tag] = kg
            if last is None or abs(kg - last) > p.plateau_split_rel * last:
                return None
            why = f"as on her last lone pass ({last:.0f} kg): she lost weight"
        else:
            return None
        return (chosen, f"{d[1]}; a lone pass {kg / ref - 1:+.0%} from her reference {ref:.0f} kg, "
                f"{why}: {d2[1]}", *d2[2:])

    def _close(self, ep: _Episode, b: int, right_kind: str) -> tuple[list[Crossing], int]:
        """The section's crossing, with those of unread cows found in it, in time order."""
        a = ep.sec_start
        ref = self.reference_weight(ep.sec_tag) if ep.sec_tag is not None else None
        if ref is not None and not (math.isfinite(ref) and ref > 0):
            ref = None
        # her own (first) read: she is not alone with four legs before it
        read_at = ep.sec_read if ep.sec_tag is not None else None
        leader = None
        if (self.params.weigh_unread and ref is not None and read_at is not None
                and ep.sec_cut == ep.start and ep.left == "empty"):
            leader = self._unread_leader(ep, ref, read_at, b, right_kind)
        if leader is None:  # (the load came on with the leader: her own phase is not known)
            self._learn_read_phase(ep, b, ref)  # her own read counts for her own section too
        else:
            # she came on behind the leader, not onto the empty platform: she stepped on no
            # earlier than where the leader's "2" ended, and is judged as a cow in a crowd
            ep.sec_cut, ep.unread_leader = leader[1], True
        d = self._decide(ep, b, right_kind, ref, read_at, merge=True)
        swung = None  # a look's choice refused as not flat only by gait swings
        first_mine, first_ref = d[2], ref
        chosen, reason = d[0], d[1]
        if (chosen is None and ref is not None and self.params.merge_rel > 0
                and reason.startswith("no subsection")):
            # §5.2 merges neighbours that weigh alike (a transition point that does not
            # exist); when the merged stretches do not weigh like her but one of the pieces
            # between two transients does, those transients were real (the "1+1" stage of a
            # crowd can weigh within merge_rel of her "2"): judge the unmerged pieces; a
            # piece found so is only trusted if the whole published stretch stays within
            # plateau_tol_rel of its median (no leg step, up or down, at either end)
            d2 = self._decide(ep, b, right_kind, ref, read_at, merge=False)
            if d2[0] is not None and self._flat(ep, d2[0]):
                d = (d2[0], "unmerged: " + d2[1], *d2[2:])
            elif d2[0] is not None and self._swung_alone(ep, d2[0], read_at):
                swung = (d2[0], f"unmerged: {d2[1]}; {self._swung_text()}", *d2[2:])
        if d[0] is None and ref is not None and self.params.swing_ratio > 0:
            # At a slow walk in a crowd the legs step on and off one by one and the stages
            # around her "2" weigh like it: no transient, no mean shift marks it, but the
            # swing does (see swing_shift_curve). Cut there too and take the stretch that
            # weighs closest to her, if no other comes close and it is flat throughout.
            d3 = self._decide(ep, b, right_kind, ref, read_at, merge=True, swing=True)
            whole = self._whole(d3[0], d3[2])
            if whole is not None and self._flat(ep, whole):
                d = (d3[0], f"cut where the swing changes (first: {d[1]}): {d3[1]}", *d3[2:])
            else:
                if swung is None and whole is not None and self._swung_alone(ep, whole, read_at):
                    swung = (d3[0], f"cut where the swing changes (first: {d[1]}): {d3[1]}; "
                             f"{self._swung_text()}", *d3[2:])
                why = d3[1] if d3[0] is None else (
                    d3[1] + f"; but its load leaves {self.plateau_tolerances()[1]:.0%} of its "
                    "median: not one stage")
                d = (None, f"{d[1]}; cut where the swing changes too: {why}", *d[2:])
        if d[0] is None and ref is not None and d[3] and self.params.swing_ratio > 0:
            # still refused in a crowd: look for her "2" as the one still stretch that
            # weighs like her, with no transient at all
            d = self._still_stage(ep, b, right_kind, ref, read_at, d) or d
        if d[0] is None and ref is not None and d[3] and right_kind == "tag":
            d = self._last_between_reads(ep, b, ref, read_at, d) or d
        if (d[0] is None and swung is not None
                and self._clear_of_follower(ep, swung[0], first_mine, ref, read_at, right_kind)):
            d = swung
        if (d[0] is None and ref is not None and self.params.swing_ratio > 0
                and self.params.level_cut):
            # last: also cut where the slow mean moves by the flatness tolerance (no
            # transient and no swing change marks her front pair leaving as the next cow's
            # steps on, "2" to "1+1"), judged like the swing cut's stretch
            d5 = self._decide(ep, b, right_kind, ref, read_at, merge=True, swing=True, levels=True)
            whole = self._whole(d5[0], d5[2])
            if (whole is not None
                    and (self._flat(ep, whole) or self._swung_alone(ep, whole, read_at))
                    and self._clear_of_follower(ep, d5[0], first_mine, ref, read_at, right_kind)):
                d = (d5[0], f"{d[1]}; cut where the slow mean shifts by "
                     f"{self.params.plateau_tol_rel:.0%} too: {d5[1]}", *d5[2:])
        if (d[0] is None and ref is not None and d[3] and right_kind == "tag"
                and self.params.between_reads_swing_sigma_rel > 0):
            # the very last look: the stretch between the reads, swinging with her gait
            d = self._last_between_reads(ep, b, ref, read_at, d, True) or d
        weighed_as_ref = d[0] is not None
        if (d[0] is None and ref is not None and not d[3]
                and d[1].startswith("no subsection")):
            d4 = self._unmatched_lone(ep, b, right_kind, ref, read_at, d)
            if d4 is not None:
                d, ref = d4, None  # her reference is off: labelled as with none
        if d[0] is not None and not d[3]:
            # A lone pass's plateau runs from her hind-on to her front-off; but a cow that
            # follows (or led) her unread can swap her front pair for her neighbour's within a
            # stride, so no transient marks it, and "1+1" weighs like one cow: the plateau
            # then holds two cows' stages, one of them swinging hard (two straddling cows).
            # Her own "2" is as steady as the crowd's kept stretch everywhere along it.
            step = self._steps_inside(ep, d[0])
            if step is not None:
                d = (None, d[1] + f"; but a {self._swing_window() / self.params.rate_hz:.1f} s "
                     f"stretch inside it steps by {step:.1f} x the halves tolerance (> "
                     f"lone_step_ratio {self.params.lone_step_ratio:g}): a stage no transient "
                     "marked, not weighed", *d[2:])
            else:
                two = self._two_walked(ep, d[0])
                if two is not None:
                    d = (None, d[1] + two, *d[2:])
        if weighed_as_ref and d[0] is not None and ep.sec_tag is not None:
            self._lone_below_kg.pop(ep.sec_tag, None)  # weighed as she weighs: no loss to confirm
        chosen, reason, mine, crowded, b_cut, plateau_s, peaks = d
        follower = None
        if (self.params.weigh_unread and first_ref is not None and read_at is not None
                and right_kind == "empty"):
            follower = self._unread_follower(ep, first_mine, first_ref, chosen, read_at)
            if (follower is not None and chosen is None and ref is not None
                    and self._first_on(ep, first_mine, ref, read_at)):
                redo = self._before_follower(ep, follower, ref, read_at)
                if redo is not None:
                    chosen, plateau_s = redo[0], redo[5]
                    reason += f"; judged again up to where the unread follower came on: {redo[1]}"
        if (chosen is not None and ref is not None and ep.left == "empty" and leader is None
                and follower is None):
            # after her own choice: it judges the next passes
            if not crowded and right_kind == "empty" and not _two_cows(mine, ref):
                self._learn_swing(ep, chosen)  # a lone pass
                self._learn_pace(ep, chosen)
            elif crowded and ep.sec_cut == ep.start and right_kind == "tag" and b_cut < b:
                # an episode leader whose stretch runs from her hind-on to the next cow's
                # step-on, a rise that was seen: two transients bound her alone stage
                whole = next((m for m in mine if m.start == chosen.start), None)
                if whole is not None and whole.end <= b_cut:
                    self._learn_swing(ep, whole)
        ep.sec_alone_seen = plateau_s > 0  # chosen before the last checks
        for pk in peaks:
            if a <= pk < b:
                self._transients.append(self._time(pk))
        level = ref if ref is not None else (chosen.mean_kg if chosen is not None else None)
        if level is None and mine:
            level = max(s.mean_kg for s in mine)
        if _two_cows(mine, level) or leader is not None or follower is not None:
            crowded = True
        stages = self._label(mine, level, chosen, crowded)
        t_on = ep.sec_t_ns if ep.sec_left != "empty" else self._time(a)
        t_off = self._time(b) if right_kind != "flush" else self._time(b - 1) + self._period_ns
        out = []
        if leader is not None:
            reason += "; an unread cow stood alone before her read: weighed without a tag"
            out.append(self._unread_crossing(
                ep, leader[0], self._time(a), self._time(leader[1]),
                f"a cow whose read was missed led {ep.sec_tag} onto the platform: her \"2\" came "
                "on from the empty platform with her front pair and ended before that cow's "
                "read; the min_alone_s from her hind-on kept"))
        if follower is not None:
            reason += "; an unread cow followed her: weighed without a tag"
        if chosen is None:
            s = e = a
            status = "unweighable"
        else:
            s, e = chosen.core_start, chosen.core_end
            status = "long" if plateau_s > self.params.long_crossing_s else "ok"
        samples = np.array(self._raw[s - self._base : e - self._base], dtype=np.float64)
        samples -= ep.zero_kg
        if ep.sec_tag is None:
            reason = "no tag read during the section; " + reason
        if right_kind in ("gap", "timeout", "flush"):
            reason += f"; section closed by {right_kind}"
        c = Crossing(
            index=self._published, tag=ep.sec_tag, tag_source=ep.sec_source, t_on_ns=int(t_on),
            t_off_ns=int(t_off), start=int(s), end=int(e), t_start_ns=int(self._time(s)),
            t_end_ns=int(self._time(e - 1) + self._period_ns) if e > s else int(self._time(s)),
            stages=stages, crowded=bool(crowded), status=status, reason=reason,
            samples_kg=samples, rate_hz=float(self.params.rate_hz))
        self._published += 1
        out.append(c)
        if follower is not None:
            # her stretch, too, ends where her front pair left: weighed up to twice as long,
            # when a stage between showed the change of cow (else it lies inside her plateau)
            kept = follower[0]
            plateau = next((m for m in first_mine if (m.start, m.end) == (kept.start, kept.end)),
                           None) if follower[3] else None
            longer = self._crowd_right(ep, plateau) if plateau is not None else None
            more = "" if longer is None else (
                f", then the last {(longer.core_end - longer.core_start) / self.params.rate_hz:.1f} s "
                "weighed (one stage)")
            out.append(self._unread_crossing(
                ep, longer or kept, self._time(follower[1]), t_off,
                f"a cow whose read was missed followed {ep.sec_tag}: {follower[2]}, her \"2\" "
                "is the last full-weight plateau, followed by her hind pair only; the "
                f"min_alone_s before her front pair left kept{more}"))
        return out, b_cut

    def _unread_crossing(self, ep: _Episode, sub: Subsection, t_on: int, t_off: int,
                         reason: str) -> Crossing:
        """The crossing, with no tag, of a cow whose read was missed (``sub``'s core)."""
        s, e = sub.core_start, sub.core_end
        samples = np.array(self._raw[s - self._base : e - self._base], dtype=np.float64)
        c = Crossing(
            index=self._published, tag=None, tag_source="none", t_on_ns=int(t_on),
            t_off_ns=int(t_off), start=int(s), end=int(e), t_start_ns=int(self._time(s)),
            t_end_ns=int(self._time(e - 1) + self._period_ns), stages=("2",), crowded=True,
            status="ok", reason="no tag read: " + reason, samples_kg=samples - ep.zero_kg,
            rate_hz=float(self.params.rate_hz))
        self._published += 1
        self.n_unread += 1
        return c

    def _between_reads(self, chosen: Subsection, read_at: int | None, b: int) -> Subsection | None:
        """The crowd's stretch centred between her read and the next cow's (``b``), or ``None``.

        For a crowded plateau that runs past the next cow's read with no transient between:
        neither end of her "2" was seen. With her step-on at ``s``, her hind-on ``H`` later and
        the read phase ``phi`` (:meth:`read_phase`), her read is at ``s + phi H`` and her alone
        stage runs from her hind-on ``s + H`` to the next cow's step-on ``s'``, whose read is
        at ``s' + phi H'``. The reads' middle is the alone stage's middle when ``phi = 1/2``
        (and off by ``(1/2 - phi) H`` for a next cow at her pace, ``H' = H``), so the rule
        needs a learned phase within ``mid_read_phase_tol`` of 1/2 and the stretch inside
        the chosen core and before the next read. The last checks still judge it.
        """
        tol = self.params.mid_read_phase_tol
        phase = self.read_phase()
        if tol <= 0 or phase is None or abs(phase - 0.5) > tol or read_at is None:
            return None
        keep = self._swing_window()  # what a crowd keeps
        s0 = (read_at + b) // 2 - keep // 2
        if s0 < chosen.core_start or s0 + keep > min(chosen.core_end, b):
            return None
        return replace(chosen, core_start=s0, core_end=s0 + keep)

    def _last_between_reads(self, ep: _Episode, b: int, ref: float, read_at: int | None,
                            d: tuple, swings: bool = False) -> tuple | None:
        """A refused crowded pass weighed between her read and the next cow's; ``None``: refused.

        The last look at a crowded section that ends at the next cow's read (``b``) and that
        every rule above refused (``d``): with the antenna at about half the step-on-to-hind-on
        phase, her alone stage is centred between the two reads (see :meth:`_between_reads`),
        whichever transients were seen. The stretch there is taken when it lies inside the
        core of one of her subsections (``d[2]``, clipped at her read) that weighs within
        ``weight_tol_rel`` of ``ref``, when the load on it stays within
        ``between_reads_flat_ratio`` times the flatness tolerance of its median (no rule
        above found her "2", so the load must show one stage there), and when it passes the
        last checks of ``_verify`` as a crowd's stretch whose ends no transient marks. Never
        when two plateaus that weigh like her are separated by two cows' legs: the section
        then holds two cows (a read was missed), and the middle of it may be the unread one.
        With ``swings`` (the very last look, after every other one refused her) a stretch
        that leaves that tolerance only by gait swings (:meth:`_swings_only`) is taken too: a
        lively cow alone swings by 6-13 % within a stride, and at a tight walk no transient,
        swing change or slow-mean shift marked her "2". With no flat load to show one stage,
        its load must repeat with one gait: its whole-cycle weight (``cycles``) uncertain by
        at most ``between_reads_swing_sigma_rel`` of it, half the crowd's bar in ``weigh``
        (on development seeds 1-40, of 45 such stretches the only one more than 1 % off, a
        cow alone 0.91 s weighed 1.3 % heavy, had 1.04 %; the others at most 0.89 %).
        Returns the decision as ``_decide`` does.
        """
        p = self.params
        ok = [sub for sub in d[2] if self.cost.judge(sub, ref)[0]]
        if len(ok) >= 2 and self._overlap_between(d[2], ok, ep.sec_left == "tag"):
            return None
        for sub in d[2]:
            if not abs(sub.mean_kg - ref) <= p.weight_tol_rel * ref:
                continue
            mid = self._between_reads(sub, read_at, b)
            if mid is None:
                continue
            mid = self._recore(ep, mid)
            swung = ""
            if not self._flat(ep, mid, p.between_reads_flat_ratio):
                swung = self._swung_between(ep, mid) if swings else None
                if swung is None:
                    continue
            reason = (d[1] + "; last look: the min_alone_s-long stretch centred between her read "
                      "and the next cow's lies in a stage that weighs like her" + swung)
            chosen, reason = self._verify(ep, mid, ep.sec_start, b, "tag", ref, reason,
                                          shared=True)
            if chosen is not None:
                plateau_s = (chosen.core_end - chosen.core_start) / p.rate_hz
                return (chosen, reason, *d[2:5], plateau_s, d[6])
        return None

    def _swung_between(self, ep: _Episode, mid: Subsection) -> str | None:
        """The reason's clause when the stretch between the reads, not flat, is still her "2".

        Its load leaves the flatness tolerance only by gait swings (:meth:`_swings_only`) and
        repeats with one gait: whole cycles uncertain by at most
        ``between_reads_swing_sigma_rel`` (see :meth:`_last_between_reads`). ``None``: not.
        """
        if not self._swings_only(ep, mid):
            return None
        est = self._whole_cycles(ep, mid.core_start, mid.core_end)
        limit = self.params.between_reads_swing_sigma_rel
        if est.weight_kg is None or est.uncertainty_kg is None or not est.weight_kg > 0:
            return None
        rel = est.uncertainty_kg / est.weight_kg
        if rel > limit:
            return None
        return ("; its load leaves the flatness tolerance by gait swings only, and repeats "
                f"with one gait (whole cycles {est.weight_kg:.0f} +- {est.uncertainty_kg:.1f} kg, "
                f"{rel:.2%} <= {limit:.0%})")

    def _halves(self, ep: _Episode, s: int, e: int) -> tuple[float, float] | None:
        """Mean filtered load of the two halves of ``[s, e)``, kg; ``None`` if one is empty."""
        f = np.array(self._f[s - self._base : e - self._base]) - ep.zero_kg
        half = f.size // 2
        h0, h1 = f[:half], f[f.size - half:]
        h0, h1 = h0[np.isfinite(h0)], h1[np.isfinite(h1)]
        return (float(h0.mean()), float(h1.mean())) if h0.size and h1.size else None

    def _halves_agree(self, ep: _Episode, sub: Subsection) -> bool:
        """True if the two halves of ``sub``'s core weigh within the split tolerance of it."""
        h = self._halves(ep, sub.core_start, sub.core_end)
        split = self.plateau_tolerances(sub.core_end - sub.core_start)[0]
        return h is not None and abs(h[0] - h[1]) <= split * abs(sub.mean_kg)

    def _unread_follower(self, ep: _Episode, mine: list[Subsection], ref: float,
                         chosen: Subsection | None,
                         read_at: int) -> tuple[Subsection, int, str, bool] | None:
        """A cow whose read was missed, who followed the section's cow onto the platform.

        ``mine``: the section's subsections (it runs to the empty platform), ``ref`` the read
        cow's reference, ``chosen`` her published stretch or ``None``. A cow leaving alone
        walks "2" - "1" - empty (§5.2); one followed by another cow shows, after a stage that
        weighs like her, a stage of two cows' legs ("2+1", "1+2": more than
        ``_TWO_COWS_MIN`` times the heavier) or of one pair ("1": less than
        ``_ONE_PAIR_MAX`` of the lighter), and then the follower's "2": an acceptable
        plateau after which every stage of at least ``min_alone_s / 2`` weighs less than
        ``_ONE_PAIR_MAX`` of it, the first of them her hind pair (``_PAIR_SHARE`` of her),
        and she weighs like a cow of the herd (``_HERD_SPAN``). Of those, the one followed
        by a single stage, her hind pair leaving last (a "1+2" before her "2" is followed by
        her "2" too, which can weigh a pair's share of it); else the heaviest. It must not
        be where the read cow was weighed; when the read cow was not weighed and the
        follower weighs like her, it could be her own "2" after the previous cow's overlap
        ("1+1", which weighs like her, "1" of her front pair, "2"), unless she was the first
        on the platform (before her read only her front pair was on) or a sign below says
        it is not hers.

        The stage of two cows' legs or of one pair between them can be too short to be a
        stage of its own, merged into the plateaus around it (two cows alike, or "1+1"
        weighing like either). Two other signs then say that the last plateau is not the
        read cow's:

        - *her place in the queue* (as :meth:`_verify` judges the read cow's stretch):
          behind another cow, the kept stretch starts later than ``expected_read_gap_rel``
          (``expected_read_gap_tight_rel`` behind a cow that never stood alone) of the
          read-to-read gap after her read, where the next cow's read was due;
        - *a stage no transient marked*: she came onto the empty platform first
          (:meth:`_first_on`), a stage weighs like her, and a stretch inside the last
          plateau steps by more than ``lone_step_ratio`` x the halves tolerance
          (:meth:`_step_inside`): the follower swapped her front pair for the read cow's
          hind within a stride.

        Returns the follower's stretch, the crowd's ``min_alone_s`` before her front pair
        left (the transient that is sure), the index where the stage like the read cow
        ended (the start of the last plateau when only a sign above says so), what showed
        that she is not the read cow, and whether a stage between the two showed it (then
        that index is a boundary the load showed, not a guess); ``None`` when the load does
        not show her so.
        """
        p = self.params
        half = self.cost.min_len // 2
        ok = [n for n, s in enumerate(mine) if self.cost.judge(s, None)[0]
              and s.mean_kg > p.empty_threshold_kg]
        tails = [n for n in ok if all(math.isfinite(s.mean_kg)
                                      and s.mean_kg < _ONE_PAIR_MAX * mine[n].mean_kg
                                      for s in mine[n + 1:] if s.end - s.start >= half)]
        if not tails:
            return None

        def after(k: int) -> int | None:  # the next stage of at least min_alone_s / 2
            return next((j for j in range(k + 1, len(mine)) if mine[j].end - mine[j].start >= half),
                        None)

        def hers(k: int) -> bool:  # she weighs like a cow of the herd, her hind pair follows
            j = after(k)
            return (_HERD_SPAN * ref <= mine[k].mean_kg <= ref / _HERD_SPAN and j is not None
                    and _PAIR_SHARE[0] * mine[k].mean_kg <= mine[j].mean_kg
                    <= _PAIR_SHARE[1] * mine[k].mean_kg)

        def like_her(f: Subsection) -> bool:  # a stage that weighs like the read cow
            return abs(f.mean_kg - ref) <= p.weight_tol_rel * ref and f.core_end - f.core_start >= half

        last = [k for k in tails if hers(k) and after(after(k)) is None]
        n = max(last or tails, key=lambda k: mine[k].mean_kg)
        if not hers(n):
            return None
        c = mine[n]
        ended = None  # the end of the last stage like the read cow with a change of cow after it
        for i, f in enumerate(mine[:n]):
            if not like_her(f):
                continue
            lo = _ONE_PAIR_MAX * min(f.mean_kg, c.mean_kg)
            hi = _TWO_COWS_MIN * max(f.mean_kg, c.mean_kg)
            if any(s.mean_kg < lo or s.mean_kg > hi for s in mine[i + 1:n] if math.isfinite(s.mean_kg)):
                ended = f.end
        first = c.core_end - self._crowd_len()
        first_on = self._first_on(ep, mine, ref, read_at)
        why = "after a stage that weighs like that cow and one of two cows' legs or of one pair"
        other = self._past_due_read(ep, first)
        if other and ended is None:
            why = ("her last plateau's kept stretch starts later after that cow's read than "
                   "the gap from the previous cow's read to hers allows that cow")
        elif ended is None and first_on and p.lone_step_ratio > 0 and any(
                like_her(f) for f in mine[: n + 1]):
            step = self._steps_inside(ep, c)
            other = step is not None
            why = (f"that cow came on first, and a stretch inside the last plateau steps by "
                   f"{step or 0.0:.1f} x the halves tolerance: a change of cow no transient marked")
        seen = ended is not None
        if other and ended is None:
            ended = c.start  # where she was first seen: the change of cow is inside c
        if ended is None or (chosen is not None and chosen.core_end > c.start):
            return None
        if (chosen is None and not first_on and not other
                and abs(c.mean_kg - ref) <= p.weight_tol_rel * ref):
            return None
        kept = self._clip_core(ep, c, first)
        return (kept, ended, why, seen) if self._halves_agree(ep, kept) else None

    def _before_follower(self, ep: _Episode, follower: tuple, ref: float,
                         read_at: int | None) -> tuple | None:
        """The read cow's choice in her section before her unread follower came on.

        For a read cow refused in the whole section (two full-weight plateaus, a stage no
        transient marked) who came onto the empty platform first (:meth:`_first_on`), when
        :meth:`_unread_follower` found the cow that followed her (``follower``, as it
        returns): her "2" lies before the follower's. (Behind another cow a stage of two
        cows' legs or of one pair and the last plateau can be the previous cow's overlap and
        her own "2", and the queue sign alone does not say where the change of cow is: a
        slow cow that stood long gives it on her own "2".) Where the follower's front pair
        came on need not show: when the read cow's front pair left at that moment, the "1+1"
        of the two weighs like her and runs on to the change of cow; so only the leftmost
        ``min_alone_s - 2 * edge_guard_s`` from her own hind-on is kept (as when the next
        cow's step-on is not seen).

        - When a stage between the two showed the change of cow, the section is judged again
          up to it, and a lone pass's test of a stage no transient marked
          (``lone_step_ratio``) still applies to the whole stretch chosen.
        - When none did (the follower was told by the queue or by a step inside the last
          plateau), the change of cow lies inside that plateau, which then starts with her
          own "2": the section is judged again up to the follower's kept stretch, and the
          test of a stage no transient marked and the halves apply to the stretch kept.

        Returns the decision as ``_decide`` does, or ``None`` when nothing before the
        follower is hers.
        """
        kept, ended, _, seen = follower
        if not seen:
            ended = kept.core_start
        d = self._decide(ep, ended, "clip", ref, read_at, merge=True)
        chosen = d[0]
        if chosen is None or chosen.core_end > ended:
            return None
        if seen and self._steps_inside(ep, chosen) is not None:
            return None
        keep = self._crowd_len()
        if chosen.core_start + keep < chosen.core_end:
            chosen = self._recore(ep, replace(chosen, core_end=chosen.core_start + keep))
            d = (chosen, d[1] + "; kept on the leftmost min_alone_s-long stretch after her own "
                 "hind-on", d[2], d[3], d[4], keep / self.params.rate_hz, *d[6:])
        if not seen and (self._steps_inside(ep, chosen) is not None
                         or not self._halves_agree(ep, chosen)):
            return None
        return d

    @staticmethod
    def _first_on(ep: _Episode, mine: list[Subsection], ref: float, read_at: int) -> bool:
        """True if the section's cow came onto an empty platform first.

        The section is the episode's first, and every subsection that starts before her read
        weighs less than ``_ONE_PAIR_MAX`` of her reference ``ref``: before her read only her
        front pair was on (no unread cow stood there before her).
        """
        return ep.sec_cut == ep.start and ep.left == "empty" and all(
            s.mean_kg < _ONE_PAIR_MAX * ref for s in mine
            if s.start < read_at and math.isfinite(s.mean_kg))

    def _unread_leader(self, ep: _Episode, ref: float, read_at: int, b: int,
                       right_kind: str) -> tuple[Subsection, int] | None:
        """A cow whose read was missed, who led the section's cow onto the empty platform.

        The section is the episode's first, so it starts where the load came on. A cow
        comes on with her front pair, then her hind pair (§5.2: "1" - "2"): her "2" is the
        first acceptable plateau after the first stage that is not followed by the rise of
        her hind pair (to at least 1 / ``_PAIR_SHARE[1]`` times it: her front pair carries
        at most that share of her; the read cow's front pair stepping on after the leader's
        "2" can add less, a pair's share of a lighter cow) and has only lighter stages
        before it (under ``_ONE_PAIR_MAX`` of it: a slow cow's front pair can stand long
        enough to be an acceptable plateau itself), the longest of them her front pair
        (``_PAIR_SHARE``), and she weighs like a cow of the herd (``_HERD_SPAN``). Her
        hind-on is sure, her end is not (her front pair can leave as the read cow's comes
        on, with no transient): the ``min_alone_s - 2 * edge_guard_s`` from where the load
        reaches the level of her first ``min_alone_s`` is kept, its halves must weigh alike,
        and it must end before the read cow's read (she is not alone before it, so it is not
        her "2").

        Returns that stretch and the end of the leader's "2" (at most the read: the end of
        her crossing); ``None`` when the load does not show her so.
        """
        p = self.params
        half = self.cost.min_len // 2
        subs, _, _ = self._subsections(ep, ep.start, b, ep.left,
                                       "empty" if right_kind == "empty" else "clip", [])

        def rises(k: int) -> bool:
            nxt = next((t for t in subs[k + 1:] if t.end - t.start >= half), None)
            return nxt is not None and nxt.mean_kg * _PAIR_SHARE[1] >= subs[k].mean_kg

        def lighter_before(k: int) -> bool:  # only her front pair (and less) came on before
            return all(math.isfinite(s.mean_kg) and s.mean_kg < _ONE_PAIR_MAX * subs[k].mean_kg
                       for s in subs[:k])

        # not the first stage: she came on with her front pair (a slow cow's can be an
        # acceptable plateau of its own, lighter than her "2")
        n = next((k for k, s in enumerate(subs) if k > 0 and self.cost.judge(s, None)[0]
                  and s.mean_kg > p.empty_threshold_kg and not rises(k) and lighter_before(k)),
                 None)
        if n is None:
            return None
        c = subs[n]
        front = max(subs[:n], key=lambda s: s.end - s.start)
        if not (_PAIR_SHARE[0] * c.mean_kg <= front.mean_kg <= _PAIR_SHARE[1] * c.mean_kg
                and _HERD_SPAN * ref <= c.mean_kg <= ref / _HERD_SPAN):
            return None
        # the core of a stretch merged with a later stage that weighs alike sits at that
        # stage's level: start where the load reaches the level of her first min_alone_s
        f0 = c.start + self._guard
        f = np.array(self._f[f0 - self._base : c.end - self._base]) - ep.zero_kg
        w = f[: self.cost.min_len]
        w = w[np.isfinite(w)]
        if not w.size:
            return None
        med = float(np.median(w))
        at = np.flatnonzero(np.abs(f - med) <= p.plateau_tol_rel * abs(med))
        if not at.size:
            return None
        first = f0 + int(at[0]) + (self._guard if at[0] > 0 else 0)
        last = first + self._crowd_len()
        if last > c.core_end or last + self._guard > read_at:
            return None
        kept = self._recore(ep, replace(c, core_start=first, core_end=last))
        return (kept, min(c.end, read_at)) if self._halves_agree(ep, kept) else None

    def plateau_tolerances(self, n: int | None = None) -> tuple[float, float]:
        """The one-plateau checks' tolerances, scaled by the learned swing of a lone cow.

        Returns ``(split, flat)``: the halves of a published interval of ``n`` samples must
        weigh within ``split`` of the level, and a stretch found unmerged or by the swing
        search must stay within ``flat`` of its median. The swing is measured over what a
        crowd keeps (``min_alone_s - 2 * edge_guard_s``); the halves of a longer interval
        average over more of her gait, so for ``n`` beyond that the widening of ``split``
        shrinks in proportion (a 5 s interval whose halves differ by 7 % holds a level
        change, not a swing). ``plateau_split_rel`` and ``plateau_tol_rel`` were set
        on a scale whose lone cows swing like ``lone_split_ref`` / ``lone_flat_ref``; a scale
        or herd whose lone cows swing more (more weight on the front legs, a livelier
        platform) would refuse most crowded cows' true alone stages with them. Each is scaled
        by the median swing of the last ``swing_learn_n`` lone passes and episode leaders
        over its reference, when that exceeds ``swing_scale_min`` (at most
        ``swing_scale_max``); never tightened. Both are alone stages the checks did not pick:
        a lone pass's plateau is the first that weighs like her over her whole alone stage,
        and an episode leader's runs from her hind-on to the next cow's step-on, a rise that
        was seen; their halves average over several strides, and the short stretches
        measured inside them are not what the checks passed, so the learning does not feed
        on itself.
        """
        p = self.params
        split, flat = p.plateau_split_rel, p.plateau_tol_rel
        if p.swing_learn_n <= 0 or not self._lone_swing:
            return split, flat
        m = np.median(np.array(self._lone_swing), axis=0)
        out = []
        for tol, got, ref in ((split, m[0], p.lone_split_ref), (flat, m[1], p.lone_flat_ref)):
            k = float(got) / ref
            out.append(tol * min(k, p.swing_scale_max) if k > p.swing_scale_min else tol)
        kept = self._swing_window()
        if n is not None and n > kept:
            out[0] = split + (out[0] - split) * kept / n
        return out[0], out[1]

    def _swing_window(self) -> int:
        """Samples of the stretch a crowd keeps, over which a lone pass's swing is measured."""
        return max(2, self.cost.min_len - 2 * self._guard)

    def _learn_swing(self, ep: _Episode, chosen: Subsection) -> None:
        """Measure the swing of an alone stage (see :meth:`plateau_tolerances`).

        Over every stretch of ``min_alone_s - 2 * edge_guard_s`` (what a crowd keeps) in the
        core of ``chosen``, a tenth of that length apart: the difference of its halves' means
        and its largest departure from its median, over its mean; the value that one stretch
        in ten exceeds is hers (a stretch lies at any phase of her gait).
        """
        if self.params.swing_learn_n <= 0:
            return
        sw = self._window_swings(ep, chosen)
        if sw is not None:
            split, flat = sw
            self._lone_swing.append((float(np.percentile(split, 90)), float(np.percentile(flat, 90))))

    def _window_swings(self, ep: _Episode, sub: Subsection) -> tuple[np.ndarray, np.ndarray] | None:
        """How the load swings over every stretch a crowd would keep in ``sub``'s core.

        Over every stretch of ``min_alone_s - 2 * edge_guard_s``, a tenth of that length
        apart: the difference of its halves' means and its largest departure from its
        median, as fractions of its mean (of its median). ``None`` when the core is shorter,
        holds a non-finite sample or a level that is not positive.
        """
        n = self._swing_window()
        f = np.array(self._f[sub.core_start - self._base : sub.core_end - self._base])
        f -= ep.zero_kg
        if f.size < n or not np.isfinite(f).all():
            return None
        w = np.lib.stride_tricks.sliding_window_view(f, n)[:: max(1, n // 10)]
        level = np.abs(w.mean(axis=1))
        med = np.median(w, axis=1)
        if not (np.all(level > 0) and np.all(med != 0)):
            return None
        h = n // 2
        split = np.abs(w[:, :h].mean(axis=1) - w[:, n - h:].mean(axis=1)) / level
        flat = np.max(np.abs(w - med[:, None]), axis=1) / np.abs(med)
        return split, flat

    def _step_inside(self, ep: _Episode, sub: Subsection) -> float | None:
        """The largest step inside a lone pass's plateau, over the halves tolerance.

        The halves of each stretch a crowd would keep in ``sub``'s core (see
        :meth:`_window_swings`), their largest difference over ``plateau_tolerances``'s
        halves tolerance for such a stretch; ``None`` when it cannot be measured.
        """
        sw = self._window_swings(ep, sub)
        return None if sw is None else float(sw[0].max()) / self.plateau_tolerances()[0]

    def _lone_pace_of(self, ep: _Episode, sub: Subsection) -> float | None:
        """A lone pass's plateau length over her front pair's stage, if she walked on it.

        Her front pair's stage runs from the load coming on (the episode's start) to the
        plateau's start (her hind-on). ``None`` when the section is not the first of an
        episode that started on the empty platform, or she stood still on the plateau
        (``lone_still_rel``).
        """
        if ep.sec_start != ep.start or ep.left != "empty" or sub.start <= ep.start:
            return None
        if not sub.mean_kg > 0 or self._stillest(sub) < self.params.lone_still_rel * sub.mean_kg:
            return None
        return (sub.end - sub.start) / (sub.start - ep.start)

    def _learn_pace(self, ep: _Episode, chosen: Subsection) -> None:
        """Learn a lone pass's pace ratio (see :meth:`_two_walked`)."""
        if self.params.swing_learn_n <= 0:
            return
        pace = self._lone_pace_of(ep, chosen)
        if pace is not None:
            self._lone_pace.append(float(pace))

    def _two_walked(self, ep: _Episode, sub: Subsection) -> str | None:
        """Why a lone pass's plateau holds two cows that walked over it, or ``None``.

        A cow walking alone carries her whole weight for about (platform length - hoof
        spacing) / speed, her front pair alone for hoof spacing / speed: the ratio of the two
        is the scale's and the herd's, not hers. Two cows walking one behind the other (one
        unread), whose "2"s and overlap no transient or step parted, make a plateau
        of about (2 x platform length - hoof spacing) / speed: (2x - 1) / (x - 1) times a
        lone cow's on a platform x hoof spacings long (3.3 on the simulator's 2.3 m with 1.3
        m, 2.8 on one of 3 m). Refused when the plateau lasts more than ``lone_pace_ratio``
        times the median ratio of the last lone passes (fewer than ``_PACE_MIN_N`` learned:
        not judged), and she never stood still on it (a stop, not a second cow, makes a lone
        cow's plateau long).
        """
        p = self.params
        if p.lone_pace_ratio <= 0 or len(self._lone_pace) < _PACE_MIN_N:
            return None
        pace = self._lone_pace_of(ep, sub)
        usual = float(np.median(np.array(self._lone_pace)))
        if pace is None or pace <= p.lone_pace_ratio * usual:
            return None
        return (f"; but it lasts {pace:.2f} x her front pair's stage, more than "
                f"{p.lone_pace_ratio:g} x the {usual:.2f} of the last lone passes, and she never "
                "stood still on it: two cows walked over it one behind the other, one "
                "of them unread, not weighed")

    def _steps_inside(self, ep: _Episode, sub: Subsection) -> float | None:
        """:meth:`_step_inside` when it exceeds ``lone_step_ratio``: a stage no transient marked.

        ``None`` when it does not, cannot be measured, or the test is off.
        """
        if not self.params.lone_step_ratio > 0:
            return None
        step = self._step_inside(ep, sub)
        return step if step is not None and step > self.params.lone_step_ratio else None

    def learned(self) -> dict[str, float | int | bool | None]:
        """What the segmenter has learned of this scale and herd, for the technician.

        ``read_phase`` (see :meth:`read_phase`) from ``leaders`` episode leaders and
        ``read_at_step_on`` (the antenna reads as the cow steps on); the one-plateau
        tolerances ``plateau_split_rel`` and ``plateau_tol_rel`` (see
        :meth:`plateau_tolerances`) from ``swing_passes`` lone passes and episode leaders.
        """
        split, flat = self.plateau_tolerances()
        return {"read_phase": self.read_phase(), "leaders": len(self._phases),
                "read_at_step_on": self._read_near_step_on(),
                "plateau_split_rel": split, "plateau_tol_rel": flat,
                "swing_passes": len(self._lone_swing)}

    def learned_state(self) -> dict[str, object]:
        """What was learned, to carry over a restart (JSON-ready; see :meth:`restore_learned`).

        The antenna's read phases (:meth:`read_phase`), the alone stages' swings
        (:meth:`plateau_tolerances`), the lone passes' pace ratios (``_two_walked``; a state
        saved before them restores none) and the cows whose last lone pass weighed far below
        their reference (see ``_unmatched_lone``): without them a restarted segmenter weighs
        as on a new scale until it has seen enough cows again.
        """
        return {"version": LEARNED_STATE_VERSION, "read_phases": list(self._phases),
                "lone_swing": [list(x) for x in self._lone_swing],
                "lone_pace": list(self._lone_pace),
                "lone_below_kg": dict(self._lone_below_kg)}

    def restore_learned(self, state: object) -> None:
        """Start from a :meth:`learned_state` (checked by :func:`check_learned_state`).

        Only the newest ``read_phase_n`` / ``swing_learn_n`` entries are kept, as if learned.
        """
        got = check_learned_state(state)
        self._phases.clear()
        self._phases.extend(got["read_phases"])  # type: ignore[arg-type]
        self._lone_swing.clear()
        self._lone_pace.clear()
        if self.params.swing_learn_n > 0:
            self._lone_swing.extend(tuple(x) for x in got["lone_swing"])  # type: ignore[union-attr]
            self._lone_pace.extend(got["lone_pace"])  # type: ignore[arg-type]
        self._lone_below_kg = dict(got["lone_below_kg"])  # type: ignore[arg-type]

    def read_phase(self) -> float | None:
        """Where the antenna reads, learned: the median phase of the read between step-on and hind-on.

        0 = the tag is read as the front hooves step on (thesis §4.1; a read before it counts
        as 0), 1 = as the hind hooves do; ``None`` until an episode leader was measured.
        The tag sits on the ear, a fixed distance ahead of the front hooves, and the hind
        hooves a body length behind them, so the phase does not depend on her pace.
        """
        return float(np.median(self._phases)) if self._phases else None

    def _read_near_step_on(self) -> bool:
        ph = self.read_phase()
        return ph is not None and ph <= self.params.read_near_step_on

    def _learn_read_phase(self, ep: _Episode, b: int, ref: float | None) -> None:
        """Measure the read's phase on an episode leader with a reference weight (see :meth:`read_phase`).

        Her step-on is where the load came on (nobody stood on the platform before her); her
        hind legs are on where the load first weighs like her (within ``weight_tol_rel`` of
        her reference: her front legs carry about half of it, each hind hoof a quarter),
        before her section ends. That is hers: the next cow cannot step on before the
        leader's hind legs are on (a cow is longer than the gap between her hooves).
        """
        if (ep.left != "empty" or ep.sec_cut != ep.start or ep.sec_read is None
                or ref is None):
            return
        f = np.array(self._f[ep.start - self._base : b - self._base]) - ep.zero_kg
        up = np.flatnonzero(f >= (1 - self.params.weight_tol_rel) * ref)
        if not up.size or up[0] < self._guard:
            return
        phase = (ep.sec_read - ep.start) / float(up[0])  # >= 0: the read is clamped to start
        if phase <= 1.5:
            self._phases.append(phase)

    def _after_hind_on(self, ep: _Episode, mine: list[Subsection], hind_on: int, a: int, b: int,
                       ref: float, reason: str) -> tuple[Subsection | None, str]:
        """Her "2" stage when only its left end, her own hind-on rise, was seen.

        In sequences "2" - "1" - "1+1" (§5.2 cases 3 and 4) the "1" stage can be almost
        zero (Fig. 5.15): her front legs leave as the next cow's come on, the load hardly
        changes, no transient marks the end of her "2" and the subsection from her hind-on
        runs on into "1+1" and past the next read.  Its left end is sure (a rise of a pair
        of legs into a plateau at her reference weight is her hind-on: the previous cow's
        overlap "1+2" weighs far more), so the stretch that starts there is judged without
        its right end: the core from the hind-on (not before her read) must last
        ``min_alone_s`` before the next cow's read and weigh like her.  The caller keeps
        only its leftmost ``min_alone_s``-long part.
        """
        p = self.params
        sub = next((s for s in mine if s.start == hind_on and s.left == "peak"), None)
        if sub is None:
            return None, reason
        first = max(sub.core_start, a + self._guard)
        end = min(sub.core_end, b - self._guard)
        if end - first < self.cost.min_len:
            return None, reason
        trial = self._recore(ep, replace(sub, core_start=first, core_end=end))
        if not abs(trial.mean_kg - ref) <= p.weight_tol_rel * ref:
            return None, reason
        # Nothing marks where "2" ends, so ask the load itself: over the min_alone_s from the
        # hind-on, the two halves must weigh alike (a "1+1" stage starting inside it moves
        # the second half; gait swings average out over each half).
        half = self.cost.min_len // 2
        f = np.array(self._f[first - self._base : first + 2 * half - self._base]) - ep.zero_kg
        h0, h1 = f[:half][np.isfinite(f[:half])], f[half:][np.isfinite(f[half:])]
        if not (h0.size and h1.size
                and abs(h0.mean() - h1.mean()) <= p.plateau_tol_rel * ref):
            return None, reason + "; the load moves within min_alone_s of her hind-on"
        return trial, (f"subsection from her hind-on, {(end - first) / p.rate_hz:.2f} s before "
                       f"the next read, matches reference {ref:.0f} kg within "
                       f"{p.weight_tol_rel:.0%}")

    def _verify(self, ep: _Episode, chosen: Subsection, a: int, b: int, right_kind: str,
                ref: float | None, reason: str, step_on_seen: bool = False,
                stood_from: int | None = None,
                shared: bool = False) -> tuple[Subsection | None, str]:
        """Last checks of the interval to be published; ``None`` when it may hold another cow.

        Every rule before this one picks a stretch from transients the detector saw; a
        missed transient (a gradual step-off, a step-on hidden by a step-off) silently
        moves a boundary into the next stage.  Two checks that need no transient:

        - *Next cow's read.*  A tag is read when the ear passes the antenna near
          mid-platform, so the next cow was already on the platform for a good part of her
          own step-on-to-read time before her read.  This cow's step-on-to-read time
          (known when her step-on was seen) measures it: the interval must end at least
          ``next_read_margin_rel`` of it before the next read, or, when the next cow's
          step-on was not seen (nothing marks the right end), ``unseen_step_on_margin_rel``
          of it: in a crowd the next cow walks at about this cow's pace, so she was on for
          about as long before her read as this cow was before hers (a fast leader's "2"
          can last less than ``min_alone_s`` and be followed by an unseen "2+1"). A next
          cow a little faster than this one is on for less: a stretch that ends between
          ``unseen_step_on_near_rel`` and that margin before the read is kept when it repeats
          with one gait as one cow alone does (see ``_repeats``).
        - *One plateau.*  The two halves of the interval must weigh alike: a level change
          inside it (a stage boundary the detector merged) moves one half by a pair of
          legs, more than ``plateau_split_rel`` of the level.
        - *Her place in the queue.*  Behind another cow, the next cow's read is expected about
          one read-to-read gap (the previous cow's read to hers) after her read; an interval
          starting later than ``expected_read_gap_rel`` of that gap after her read is where a
          next cow whose read was missed stands, not her; behind a cow that never stood alone
          (followed tightly: a short gap) ``expected_read_gap_tight_rel`` of it.  A cow that
          stood still (alone longer than ``long_crossing_s`` on a steady load: core std within
          ``plateau_tol_rel`` of its mean) did not keep the pace: for her the start of her
          plateau (``stood_from``, before a crowd's clip kept only its right end) is judged.
        - *Her weight, in a crowd.*  When another cow shared the platform (``shared``), the
          interval must weigh within ``crowd_tol_rel`` of her reference. ``weight_tol_rel``
          picks the stage that weighs like her, but stages of two cows' legs ("1+1", "1+2")
          and a stretch reaching into one land within it too; she herself changes by a few
          per cent between two milkings (rumen, udder), and her lone passes, which need no
          choice, keep bringing a real change (calving, illness) into her reference.
        """
        p = self.params
        s, e = chosen.core_start, chosen.core_end
        own = ep.sec_read
        first = s if stood_from is None else stood_from
        if self._past_due_read(ep, first):
            gap = own - ep.prev_read
            rel = self._read_gap_rel(ep)
            return None, (reason + f"; but it starts {(first - own) / p.rate_hz:.2f} s after her read, "
                          f"later than {rel:g} x the "
                          f"{gap / p.rate_hz:.2f} s from the previous cow's read to hers"
                          + ("" if ep.prev_alone else " (she never stood alone)") + ", where "
                          "the next cow's read was due: that cow's read was missed and this "
                          "stretch is hers, not weighed")
        if right_kind == "tag" and own is not None and own > ep.sec_cut:
            rel = p.next_read_margin_rel if step_on_seen else p.unseen_step_on_margin_rel
            margin = int(rel * (own - ep.sec_cut))
            near = int(p.unseen_step_on_near_rel * (own - ep.sec_cut))
            if not step_on_seen and b - margin < e <= b - near:
                alone, text = self._repeats(ep, s, e)
                reason += text
                if alone:
                    margin = near
            if e > b - margin:
                return None, (reason + f"; but it ends {(b - e) / p.rate_hz:.2f} s before the "
                              f"next cow's read, less than {rel:g} x her own "
                              f"step-on-to-read time ({(own - ep.sec_cut) / p.rate_hz:.2f} s): "
                              "the next cow may be on, not weighed")
        h = self._halves(ep, s, e)
        level = ref if ref is not None else chosen.mean_kg
        split = self.plateau_tolerances(e - s)[0]
        if h is not None and abs(h[0] - h[1]) > split * level:
            return None, (reason + f"; but its halves weigh {h[0]:.0f} and "
                          f"{h[1]:.0f} kg (> {split:.0%} apart): not one "
                          "plateau, not weighed")
        f = np.array(self._f[s - self._base : e - self._base]) - ep.zero_kg
        f = f[np.isfinite(f)]
        if shared and ref is not None and f.size and abs(f.mean() - ref) > p.crowd_tol_rel * ref:
            return None, (reason + f"; but it weighs {f.mean():.0f} kg, more than "
                          f"{p.crowd_tol_rel:.0%} from her reference {ref:.0f} kg, with another "
                          "cow on the platform: not weighed")
        return chosen, reason

    def _whole_cycles(self, ep: _Episode, s: int, e: int) -> WeightEstimate:
        """The whole-cycle estimate (``cycles``) of the raw load on ``[s, e)``, zero removed."""
        x = np.array(self._raw[s - self._base : e - self._base], dtype=np.float64) - ep.zero_kg
        return estimate_cycles(x, self.params.rate_hz)

    def _repeats(self, ep: _Episode, s: int, e: int) -> tuple[bool, str]:
        """Whether ``[s, e)`` repeats with one gait as closely as one cow alone does, and why.

        The whole-cycle estimate of the weight (``cycles``, the default estimator) over the raw
        samples: one cow alone on four legs loads the platform with a force that repeats with
        her gait, so its sliding whole-cycle means agree closely; a stretch into which the next
        cow's front pair came unseen sums two gaits and does not. Close: the estimate's 1-sigma
        uncertainty is at most ``unseen_step_on_max_sigma_rel`` of the weight. Without two
        whole gait cycles in the stretch ``cycles`` falls back to the gait-harmonic fit or the
        plain mean, and the reason names that instead of whole cycles (on the development
        seeds no such stretch was close enough to pass).
        """
        est = self._whole_cycles(ep, s, e)
        limit = self.params.unseen_step_on_max_sigma_rel
        text = "; it ends within her own step-on-to-read time of the next cow's read"
        if est.weight_kg is None or est.uncertainty_kg is None:
            return False, text + ", and no whole gait cycle shows her alone in it"
        rel = est.uncertainty_kg / abs(est.weight_kg)
        what = "whole cycles"
        if (est.reason or "").startswith((NO_PERIOD, ONE_PERIOD)):
            what = est.reason.split(" (")[0].replace(";", ",")  # the harmonic fit or the mean
        cycles = f"{what}: {est.weight_kg:.0f} +- {est.uncertainty_kg:.1f} kg, {rel:.2%}"
        if rel > limit:
            return False, f"{text}, and does not repeat with one gait ({cycles} > {limit:.1%})"
        return True, f"{text}, but repeats with one gait ({cycles}): she is alone in it"

    def _read_gap_rel(self, ep: _Episode) -> float:
        """How many read-to-read gaps after her read the next cow's read is due (see
        :meth:`_verify`); 0: not judged.
        """
        p = self.params
        near = self._read_near_step_on()
        if not ep.prev_alone:
            # (with the antenna at the step-on her own stretch starts up to her step-on-to-
            # hind-on time after her read, which a tight follower's short gap does not bound)
            return 0.0 if near else p.expected_read_gap_tight_rel
        return p.expected_read_gap_near_rel if near else p.expected_read_gap_rel

    def _past_due_read(self, ep: _Episode, first: int) -> bool:
        """True if a stretch starting at ``first`` starts where the next cow's read was due.

        Behind another cow (a previous read in the episode), later than
        :meth:`_read_gap_rel` x the gap from the previous cow's read to hers after her read:
        a next cow whose read was missed stands there, not her (:meth:`_verify`).
        """
        own = ep.sec_read
        rel = self._read_gap_rel(ep)
        if own is None or ep.prev_read is None or ep.sec_tag is None or rel <= 0:
            return False
        gap = own - ep.prev_read
        return gap > 0 and first > own + rel * gap

    def _own_hind_on(self, ep: _Episode, k: int, peaks: list[int], b: int, ref: float,
                     good: list[Subsection]) -> bool:
        """True if the rise at ``k`` is her own hind-on, not the next cow's step-on.

        ``good``: the stretches before ``k`` that weigh like her. When her tag is read as her
        front hooves step on (an antenna nearer the entry than ours, or a reader with a long
        range; thesis §4.1: "identified the time they stepped on the scale with front legs"),
        the stage after her read holds her front legs and the previous cow's hind legs:
        "1+1", which weighs like one cow. Then the previous cow's hind legs leave, hers come
        on, and the rise of that hind-on looked like the next cow's step-on with an
        acceptable plateau before it: her "2" was cut off, and "1+1" weighed as her.

        After the next cow's step-on the load holds two cows' legs (her "2" and the next
        cow's front ones, far above her weight, or her hind and the next cow's front ones,
        "1+1"); after her own hind-on she stands alone. So the rise is hers when the stretch
        from it to the next transient (or the read ``b``) lasts ``min_alone_s``, weighs
        within ``weight_tol_rel`` of ``ref``, and its stillest ``min_alone_s`` swings at least
        ``swing_ratio`` times less than that of every stretch in ``good``: legs of two cows
        stepping on and off swing the load, one cow alone on four legs does not (the
        criterion of the swing search). At a slow walk overlap stages can be as quiet; then
        the rise stays the next cow's step-on, as before.
        """
        p = self.params
        if not p.swing_ratio > 0:
            return False
        nxt = min([q for q in peaks if q > k + self._guard] + [b])
        s0, s1 = k + self._guard, nxt - self._guard
        if s1 - s0 < self.cost.min_len:
            return False
        f = np.array(self._f[s0 - self._base : s1 - self._base]) - ep.zero_kg
        if not np.isfinite(f).all() or abs(f.mean() - ref) > p.weight_tol_rel * ref:
            return False
        after = float(window_std(f, self.cost.min_len).min())
        return all(self._stillest(sub) >= p.swing_ratio * after for sub in good)

    def _crowd_len(self) -> int:
        """Samples a crowd's stretch keeps: ``min_alone_s - 2 * edge_guard_s`` (at least 1).

        Where a stage ends is only known to within a detector window, so a stretch whose
        one end no transient marks keeps ``min_alone_s`` less the edge guard at both ends.
        """
        return max(1, self.cost.min_len - 2 * self._guard)

    def _hind_on_by_phase(self, ep: _Episode, k: int, read_at: int | None, b: int) -> bool:
        """True if the rise at ``k`` is her own hind-on by its timing, not the next cow's step-on.

        At a slow walk the overlap stages are as still as her "2" and :meth:`_own_hind_on`
        cannot tell (the previous cow's hind pair and her front pair, "1+1", weigh like her
        too); the times can. Her tag is read at the learned read phase φ of her step-on to
        hind-on time (:meth:`read_phase`). With her step-on seen at ``s`` (the section's cut
        before her read), a rise at ``k`` that is her hind-on puts her read at
        ``(read - s) / (k - s)`` ≈ φ, within ``hind_on_phase_tol`` of it; were it the next
        cow's step-on, that cow would have taken ``b - k`` from her step-on to her read at
        ``b``: the rise is only taken as her hind-on when that is also at least
        ``hind_on_read_ratio`` times this cow's own step-on-to-read time (a crowd walks at
        about one pace). The next cow steps on after this cow's hind-on, so measured to it
        the phase comes out below φ. On development seeds 1-40 no rise that was the next
        cow's step-on passed both tests (285 / 166 with this cow's step-on seen, default /
        alt physics), 6 / 3 of her own hind-ons did.
        """
        p = self.params
        phase = self._timed_read_phase(ep, read_at)
        s = ep.sec_cut
        if phase is None or not read_at < k < b:
            return False
        own = read_at - s
        return (abs(own / (k - s) / phase - 1) <= p.hind_on_phase_tol
                and b - k >= p.hind_on_read_ratio * own)

    def _timed_read_phase(self, ep: _Episode, read_at: int | None) -> float | None:
        """The learned read phase, when her read can time her hind-on by it; else ``None``.

        That needs the timing on (``hind_on_phase_tol`` > 0), a phase learned, her read, and
        her step-on seen before it (the section's cut, more than a guard before the read).
        """
        phase = self.read_phase()
        if (not self.params.hind_on_phase_tol > 0 or phase is None or not phase > 0
                or read_at is None or not ep.sec_cut + self._guard < read_at):
            return None
        return phase

    def _stillest(self, sub: Subsection) -> float:
        """Smallest standard deviation of the filtered load over ``min_alone_s`` in ``sub``, kg.

        ``inf`` when ``sub`` is shorter or holds a non-finite sample.
        """
        n = self.cost.min_len
        f = np.array(self._f[sub.start - self._base : sub.end - self._base])
        if f.size < n or not np.isfinite(f).all():
            return math.inf
        return float(window_std(f, n).min())

    def _core_load(self, ep: _Episode, sub: Subsection) -> np.ndarray:
        """The filtered, zero-corrected load on ``sub``'s core, finite samples only, kg."""
        f = np.array(self._f[sub.core_start - self._base : sub.core_end - self._base])
        return f[np.isfinite(f)] - ep.zero_kg

    @staticmethod
    def _whole(chosen: Subsection | None, mine: list[Subsection]) -> Subsection | None:
        """The subsection of ``mine`` that ``chosen`` (a look's kept stretch) was cut from."""
        if chosen is None:
            return None
        return next((m for m in mine if m.start == chosen.start), None)

    def _flat(self, ep: _Episode, sub: Subsection, ratio: float = 1.0) -> bool:
        """True if the filtered load on ``sub``'s core never leaves ``plateau_tol_rel`` of its median.

        One stage throughout: no pair of legs stepping on or off at either end. The
        tolerance is the learned one (``plateau_tolerances``), times ``ratio``.
        """
        f = self._core_load(ep, sub)
        if not f.size:
            return False
        med = float(np.median(f))
        return bool(np.all(np.abs(f - med) <= ratio * self.plateau_tolerances()[1] * abs(med)))

    def _swung_text(self) -> str:
        """The reason's clause for a stretch weighed by :meth:`_swung_alone`."""
        p = self.params
        return (f"its load leaves {self.plateau_tolerances()[1]:.0%} of its median by gait swings "
                f"only (averaged over {p.swing_smooth_s:g} s it stays within, >= "
                f"{p.swing_smooth_gain:g} x closer), and no other look found her \"2\"")

    def _swung_alone(self, ep: _Episode, whole: Subsection, read_at: int | None) -> bool:
        """True if a look's stretch ``whole``, not flat, can still be her "2".

        The looks are the unmerged pieces' (its kept stretch) and the swing cut's (the whole
        stretch between its cuts), the first that finds one, and the slow-mean look's.

        Its load leaves the flatness tolerance only by gait swings (:meth:`_swings_only`);
        its start is a transient or a swing change, not her section's (her "2" starts at her
        hind-on, after her read: a stretch that starts where her section does, her step-on or
        her read, begins with the stage her read fell in, "1+1" in a crowd); and it does not
        start after her hind-on was due (:meth:`_after_hind_on_due`).
        """
        at_section_start = whole.left == "cut" and whole.start <= ep.sec_cut + self._guard
        return (not at_section_start and self._swings_only(ep, whole)
                and not self._after_hind_on_due(ep, whole.core_start, read_at))

    def _clear_of_follower(self, ep: _Episode, chosen: Subsection, mine: list[Subsection],
                           ref: float, read_at: int | None, right_kind: str) -> bool:
        """True unless ``chosen`` reaches into the plateau of an unread follower the load shows.

        For the last looks at a refused read cow: her stretch must not be taken at the cost of
        the follower's, which :meth:`_unread_follower` then refuses as the read cow's.
        """
        if not (self.params.weigh_unread and read_at is not None and right_kind == "empty"):
            return True
        fol = self._unread_follower(ep, mine, ref, None, read_at)
        return fol is None or chosen.core_end <= fol[1]

    def _swings_only(self, ep: _Episode, sub: Subsection) -> bool:
        """True if the load on ``sub``'s core leaves the flatness tolerance only by gait swings.

        :meth:`_flat` judges every sample; a heavy or lively cow standing alone swings by
        6-13 % of her weight within a stride (development seeds), more than the tolerance.
        A pair of legs stepping on or off moves the level for good, which averaging does not
        undo; a swing averages out. So: the moving mean over ``swing_smooth_s`` stays within
        the flatness tolerance of the median, and its largest departure is at most 1 /
        ``swing_smooth_gain`` of the load's own (on development seeds 1-40, a slow "1+1", as
        quiet as her "2", leaves the tolerance by a few tenths of a per cent, and averaging
        hardly shrinks that).
        """
        p = self.params
        w = int(round(p.swing_smooth_s * p.rate_hz))
        f = self._core_load(ep, sub)
        if w < 2 or f.size < w:
            return False
        med = float(np.median(f))
        raw = float(np.max(np.abs(f - med)))
        mean = np.convolve(f, np.ones(w) / w, mode="valid")
        smooth = float(np.max(np.abs(mean - med)))
        return (smooth <= self.plateau_tolerances()[1] * abs(med)
                and smooth * p.swing_smooth_gain <= raw)

    def _after_hind_on_due(self, ep: _Episode, start: int, read_at: int | None) -> bool:
        """True if a stretch starting at ``start`` starts after her hind-on was due.

        With her step-on seen at ``s`` (the section's cut before her read), her read at the
        learned read phase φ puts her hind-on at ``s + (read - s) / φ``; a stretch starting
        later than that over (1 - ``hind_on_phase_tol``) is a next cow's whose read was
        missed. ``False`` when this cannot be told.
        """
        phase = self._timed_read_phase(ep, read_at)
        if phase is None:
            return False
        s = ep.sec_cut
        return start - s > (read_at - s) / phase / (1 - self.params.hind_on_phase_tol)

    def _crowd_right(self, ep: _Episode, chosen: Subsection) -> Subsection | None:
        """More of the right end of a crowded plateau than the crowd keeps; ``None``: no more.

        The right end is sure (a transient: her front pair leaving, §5.2), the left may
        hold the previous cow's overlap, so the crowd keeps ``min_alone_s - 2 *
        edge_guard_s`` before it. But a mean over less than one swing of the gait depends
        on where in the swing it starts, and that stretch always ends at about the same
        phase of her gait (a front hoof landing beyond the platform): for a slow cow, whose
        stride lasts several seconds, that is a bias, not noise. On development seeds 1-10
        (cows alone 2.5 s and more), the last 0.8 s of the true alone stage weigh +0.35 %
        on average (sd 0.50 %) on our physics and +0.58 % (sd 0.70 %) with 60 % of the
        weight on the front legs; the last 1.6 s +0.04 % (0.27 %) and +0.06 % (0.38 %).
        So it is kept longer, up to ``crowd_keep_max_rel`` times that, when the longer
        stretch is still one stage: it stays within the flatness tolerance of its median
        (:meth:`_flat`) and its halves weigh alike (:meth:`_halves_agree`), so no overlap
        stage at another level came in with it. Whether she is weighed at all is judged on
        the crowd's stretch, as before (:meth:`_verify` for a read cow; for an unread follower,
        :meth:`_unread_follower`, whose stretch is lengthened only when a stage between the two
        cows showed the change of cow); only what is weighed grows. The longer
        stretch can start in the end of her hind-on, where her last hind hoof is still on the
        floor at the tail of its stance and carries little (development seeds 1-6: up to
        0.35 s before her alone stage on the alt physics, none of those weights 0.2 % off).
        """
        keep = self._crowd_len()
        longer = max(chosen.core_start, chosen.core_end - int(self.params.crowd_keep_max_rel * keep))
        if longer >= chosen.core_end - keep:
            return None
        cand = self._clip_core(ep, chosen, longer)
        return cand if self._flat(ep, cand) and self._halves_agree(ep, cand) else None

    def _clip_core(self, ep: _Episode, sub: Subsection, first: int) -> Subsection:
        """``sub`` with its core starting no earlier than ``first`` (mean and std redone)."""
        if sub.core_start >= first:
            return sub
        clipped = replace(sub, core_start=min(first, sub.core_end))
        core = self._core_load(ep, clipped)
        if not core.size:
            return replace(clipped, core_end=clipped.core_start)
        return replace(clipped, mean_kg=float(core.mean()), std_kg=float(core.std()))

    def _recore(self, ep: _Episode, sub: Subsection) -> Subsection:
        """``sub`` with mean and std recomputed over its (changed) core."""
        core = self._core_load(ep, sub)
        if not core.size:
            return sub
        return replace(sub, mean_kg=float(core.mean()), std_kg=float(core.std()))

    def _rise(self, ep: _Episode, k: int, lo: int, hi: int) -> float:
        """Mean load in the detector window after transient ``k`` minus the one before, kg."""
        w, g = self._ld, self._ld // 2
        before = np.array(self._f[max(lo, k - g - w) - self._base : max(lo, k - g) - self._base])
        after = np.array(self._f[min(hi, k + g) - self._base : min(hi, k + g + w) - self._base])
        before, after = before[np.isfinite(before)], after[np.isfinite(after)]
        if not before.size or not after.size:
            return -math.inf
        return float(after.mean() - before.mean())

    def _subsections(self, ep: _Episode, lo: int, hi: int, lo_kind: str, hi_kind: str,
                     forced: list[int], merge: bool = True, swing: bool = False,
                     levels: bool = False) -> tuple[list[Subsection], list[int], float]:
        p = self.params
        f = np.array(self._f[lo - self._base : hi - self._base]) - ep.zero_kg
        self._detect(lo, hi)
        d = np.array(self._d[lo - self._base : hi - self._base])
        finite = f[np.isfinite(f)]
        level = float(np.percentile(finite, 90)) if finite.size else 0.0
        level = max(level, p.empty_threshold_kg)
        # a step of transient_prominence_rel x level, through the detector's step gain
        prom = p.transient_prominence_rel * level * self._det.step_gain
        peaks = [int(k) + lo for k in find_transients(d, prom, min_distance=max(1, self._ld // 4))]
        if self._slow > 0:
            # second, longer search for gradual transients (a slow cow's legs leaving one
            # by one over a stride): a mean shift between two windows of slow_detector_s,
            # where gait swings average out, kept only where the fast detector saw nothing
            ms = mean_shift_curve(f, self._slow)
            slow = [int(k) + lo for k in find_transients(
                ms, p.transient_prominence_rel * level, min_distance=self._slow)]
            near = self._ld // 2
            peaks = sorted(peaks + [k for k in slow if all(abs(k - q) > near for q in peaks)])
        swings: set[int] = set()
        if swing and self._slow > 1:
            sw = swing_shift_curve(f, self._slow, p.swing_floor_rel * level)
            found = [int(k) + lo for k in find_transients(sw, math.log(p.swing_ratio),
                                                            min_distance=self._slow)]
            near = self._ld // 2
            swings = {k for k in found if all(abs(k - q) > near for q in peaks)}
            if levels:
                # and where the mean over the slow windows (gait swings average out) moves by
                # the flatness tolerance: her front pair leaving as the next cow's steps on
                # ("2" to "1+1") changes the load by less than a pair of legs
                ms = mean_shift_curve(f, self._slow)
                shift = [int(k) + lo for k in find_transients(ms, p.plateau_tol_rel * level,
                                                              min_distance=self._slow)]
                swings |= {k for k in shift if all(abs(k - q) > near for q in [*peaks, *swings])}
            peaks = sorted([*peaks, *swings])
        raw_peaks = peaks
        peaks = [k for k in peaks if all(abs(k - c) > self._guard for c in forced)]
        inner = sorted([(k, "swing" if k in swings else "peak") for k in peaks]
                       + [(c, "cut") for c in forced])
        bounds = [(lo, lo_kind), *inner, (hi, hi_kind)]
        # a peak that sits on the episode edge is that edge's own transient
        bounds = [bd for n, bd in enumerate(bounds)
                  if n in (0, len(bounds) - 1)
                  or (bd[0] - lo > self._guard and hi - bd[0] > self._guard)]

        def make(b0: tuple[int, str], b1: tuple[int, str]) -> Subsection:
            i0, i1 = b0[0], max(b1[0], b0[0] + 1)
            seg = f[i0 - lo : i1 - lo]
            ok = np.isfinite(seg)
            if not ok.any():
                return Subsection(i0, i1, b0[1], b1[1], math.nan, math.nan, i0, i0)
            # plateau statistics: the part within plateau_tol_rel of the median level is the
            # stage itself; what lies outside it near the ends is the (slow, leg-by-leg)
            # transition that the detector maximum only marks the middle of
            med = float(np.median(seg[ok]))
            inside = np.flatnonzero(ok & (np.abs(seg - med) <= p.plateau_tol_rel * abs(med)))
            if inside.size:
                j0 = i0 + int(inside[0]) + self._guard
                j1 = i0 + int(inside[-1]) + 1 - self._guard
            else:
                j0 = j1 = i0
            if j1 <= j0:
                j0 = j1 = (i0 + i1) // 2
                core = seg[ok]
            else:
                core = f[j0 - lo : j1 - lo]
                core = core[np.isfinite(core)]
            return Subsection(i0, i1, b0[1], b1[1], float(core.mean()), float(core.std()),
                              j0, j1)

        subs = [make(bounds[n], bounds[n + 1]) for n in range(len(bounds) - 1)]
        # §5.2: where a transition point does not exist, neighbours weigh alike: merge them
        while merge and len(subs) > 1 and p.merge_rel > 0:
            diffs = [abs(subs[n].mean_kg - subs[n + 1].mean_kg) for n in range(len(subs) - 1)]
            diffs = [dd if math.isfinite(dd) and subs[n].right not in ("cut", "swing") else math.inf
                     for n, dd in enumerate(diffs)]
            n = int(np.argmin(diffs))
            if not diffs[n] < p.merge_rel * level:
                break
            merged = make((subs[n].start, subs[n].left), (subs[n + 1].end, subs[n + 1].right))
            subs[n : n + 2] = [merged]
        return subs, raw_peaks, level

    def _choose(self, mine: list[Subsection], ref: float | None, crowded: bool,
                follows: bool = False, stillness: Callable[[Subsection], float] | None = None,
                first_on: bool = False) -> tuple[Subsection | None, str]:
        """The subsection that is her "2", or ``None`` and why (the cost and §5.2's rules).

        ``stillness`` (the swing search, see ``_close``): the acceptable stretch that weighs
        closest to ``ref`` is taken instead of the rightmost; when several weigh within
        ``swing_unique_rel`` of it, the one whose stillest ``min_alone_s`` swings at least
        ``swing_ratio`` times less than any other (she stands alone there, the others
        straddle an edge), else none.

        ``first_on`` (see :meth:`_first_on`): she came onto an empty platform and only her
        front pair was on before her read, with the antenna after the step-on. Of two
        full-weight plateaus with one pair of legs between, the first is then hers (her front
        pair, then her "2"; the second is a cow that followed her unread), if it weighs
        like her.
        """
        p = self.params
        verdicts = [(s, *self.cost.judge(s, ref)) for s in mine]
        ok = [s for s, good, _ in verdicts if good]
        if ref is None:
            ok = [s for s in ok if s.mean_kg > p.empty_threshold_kg]
        if not ok:
            long_enough = [s for s, _, why in verdicts if "<" not in why and "bounded" not in why]
            if ref is not None:
                best = min(long_enough, key=lambda s: abs(s.mean_kg - ref), default=None)
                tail = (f" (closest: {best.mean_kg:.0f} kg over "
                        f"{(best.end - best.start) / p.rate_hz:.2f} s)" if best else "")
                return None, (f"no subsection >= {p.min_alone_s} s matches reference "
                              f"{ref:.0f} kg{tail}")
            return None, f"no subsection >= {p.min_alone_s} s between two transients"
        if len(ok) >= 2 and self._overlap_between(mine, ok, follows):
            return None, (f"{len(ok)} plateaus >= {p.min_alone_s} s ("
                          + ", ".join(f"{s.mean_kg:.0f}" for s in ok)
                          + " kg) separated by two cows on the platform: the section holds two "
                          "cows (missed tag read?); not weighed rather than risk the wrong cow")
        if not crowded and self._two_full_plateaus(mine, ref if ref is not None
                                                   else max(s.mean_kg for s in ok)):
            first = next((s for s in mine if self._full(s, ref)), None) if first_on else None
            if first is not None and first is ok[0]:
                return first, ("first of two full-weight plateaus with one pair of legs between "
                               "them: she came on first (only her front pair before her read), "
                               "the second is a cow that followed her unread")
            return None, ("one tag read but two full-weight plateaus with one pair of legs "
                          "between them: a lone cow has one \"2\" stage, so a second cow "
                          "crossed (missed tag read?); not weighed rather than risk the "
                          "wrong cow")
        if not crowded and ref is not None and stillness is None and len(ok) >= 2:
            # One read and no other cow's read in the episode: there is no previous cow whose
            # overlap stages precede her "2" (the reason for §5.2's rightmost rule), and no
            # stretch before her own read is kept. A lone cow has one "2", so a second stretch
            # that weighs like her but was not merged with the first is an unread cow that
            # followed her onto the platform: the first is hers.
            return ok[0], (f"first of {len(ok)} subsection(s) >= {p.min_alone_s} s matching "
                           f"reference {ref:.0f} kg within {p.weight_tol_rel:.0%}, one tag read: "
                           "a second one is a cow that followed unread")
        if ref is not None and stillness is not None:
            ok.sort(key=lambda s: abs(s.mean_kg - ref))
            near = [s for s in ok if abs(s.mean_kg - ref) <= p.swing_unique_rel * ref]
            if len(near) > 1:
                swing = {s.start: stillness(s) for s in near}
                by_swing = sorted(near, key=lambda s: swing[s.start])
                if swing[by_swing[0].start] * p.swing_ratio <= swing[by_swing[1].start]:
                    return by_swing[0], (
                        f"of {len(near)} stretches within {p.swing_unique_rel:.0%} of reference "
                        f"{ref:.0f} kg, the one that swings >= {p.swing_ratio:g} x less than "
                        "the others (she stands alone there)")
            if len(ok) > 1 and abs(ok[1].mean_kg - ref) <= p.swing_unique_rel * ref:
                return None, (f"{len(ok)} stretches between swing changes weigh within "
                              f"{p.swing_unique_rel:.0%} of reference {ref:.0f} kg ("
                              + ", ".join(f"{s.mean_kg:.0f}" for s in ok[:2])
                              + " kg): which is her \"2\" is not known, not weighed")
            return ok[0], (f"closest to reference {ref:.0f} kg of {len(ok)} stretch(es) >= "
                           f"{p.min_alone_s} s, none other within {p.swing_unique_rel:.0%}")
        if ref is not None:
            chosen = ok[-1]  # §5.2: several match -> the rightmost is stage "2"
            return chosen, (f"rightmost of {len(ok)} subsection(s) >= {p.min_alone_s} s matching "
                            f"reference {ref:.0f} kg within {p.weight_tol_rel:.0%}")
        if not crowded:
            # one cow alone on the platform: her whole weight is the highest long plateau
            chosen = max(ok, key=lambda s: s.mean_kg)
            # ... unless a shorter stage of the pass weighs clearly more: then her "2" was
            # too short and the long plateau is one pair of legs ("1", about half of her)
            top = max((s.mean_kg for s in mine if math.isfinite(s.mean_kg)), default=0.0)
            if top > 1.25 * chosen.mean_kg:
                return None, (f"no reference weight: the longest plateaus of the lone pass "
                              f"({chosen.mean_kg:.0f} kg) weigh far less than a shorter stage "
                              f"({top:.0f} kg): one pair of legs, not weighed")
            return chosen, "no reference weight: highest plateau >= min_alone_s of a lone pass"
        # In a crowd, "1+1" / "1+2" plateaus last as long as her "2" and, without her
        # weight, nothing in the load tells them apart: not weighed rather than a guess.
        return None, (f"no reference weight and another cow on the platform: {len(ok)} "
                      f"plateau(s) >= {p.min_alone_s} s ("
                      + ", ".join(f"{s.mean_kg:.0f}" for s in ok)
                      + " kg) cannot be told from overlap stages")

    def _two_full_plateaus(self, mine: list[Subsection], level: float) -> bool:
        """True if two stretches weigh like a whole cow with a one-pair stage between.

        A full-weight plateau is a subsection whose mean is at least 0.85 x ``level`` over
        a core of at least ``min_alone_s / 2``; a one-pair stage ("1") weighs under
        0.75 x ``level`` (a pair carries about half of her).  A lone cow walks "1" - "2" -
        "1" (standing still keeps her in "2"), so "2" - "1" - "2" under one read is two
        cows, whichever of them the read belongs to.
        """
        state = 0  # 0: nothing yet, 1: a full plateau seen, 2: then a one-pair stage
        for s in mine:
            if not math.isfinite(s.mean_kg):
                continue
            full = self._full(s, level)
            if full and state == 2:
                return True
            if full:
                state = 1
            elif state == 1 and s.mean_kg < 0.75 * level:
                state = 2
        return False

    def _full(self, s: Subsection, level: float) -> bool:
        """True if ``s`` weighs like a whole cow of ``level`` kg (see :meth:`_two_full_plateaus`)."""
        return bool(s.mean_kg >= 0.85 * level and s.core_end - s.core_start >= self.cost.min_len // 2)

    @staticmethod
    def _overlap_between(mine: list[Subsection], ok: list[Subsection], follows: bool) -> bool:
        """True if two candidates are separated by a whole change of cow.

        A load above 1.25 x both plateaus between them ("2+1" / "1+2") means a second cow
        came on between the two plateaus: they belong to different cows (a missed read).
        Except, when she stepped on behind another cow (``follows``: the section starts at
        her read, not on an empty platform), if the heavier load is the only stage between
        them: one leg-pair change each way, her hind pair on and the previous cow's hind
        pair off, is the crowd's "1+1" - "1+2" - "2" (§5.2), where the rightmost is hers.
        One cow's "2" giving way to another's takes the leaving cow's two pairs off and the
        coming cow's two pairs on, so two or more stages lie between.
        """
        pos = [mine.index(s) for s in ok]
        for a, b in zip(pos, pos[1:], strict=False):
            top = 1.25 * max(mine[a].mean_kg, mine[b].mean_kg)
            if (not follows or b - a - 1 >= 2) and any(mine[n].mean_kg > top
                                                     for n in range(a + 1, b)):
                return True
        return False

    @staticmethod
    def _label(mine: list[Subsection], level: float | None, chosen: Subsection | None,
               crowded: bool) -> tuple[str, ...]:
        if level is None or not level > 0:
            return tuple("?" for _ in mine)
        out = []
        seen_chosen = False
        for s in mine:
            r = s.mean_kg / level if math.isfinite(s.mean_kg) else 0.0
            if s is chosen:
                out.append("2")
                seen_chosen = True
            elif r < 0.25:
                out.append("0")
            elif r < 0.75:
                out.append("1")
            elif r < 1.25:
                out.append("1+1" if crowded else "2")
            else:
                out.append("2+1" if seen_chosen else "1+2")
        return tuple(out)
