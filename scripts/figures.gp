# figures.gp - draws figures/*.png from the CSVs btfigures wrote (run in that
# directory: scripts/figures.sh does).
set datafile separator ","
set terminal pngcairo size 900,640 font "DejaVu Sans,11"
set key top right
set grid

# ---- figure 4.1: queue length and table size over pops (paper, h = 0.0012)
set output "fig4_1.png"
set multiplot layout 2,1 title "Figure 4.1: paper (recursive sampling), h = 0.0012 (1382x777, fov 50, l_f = 1)"
set xlabel "iteration (queue pop)"
set ylabel "queue length"
plot "fig4_1.csv" using 1:2 every ::1 with lines lw 2 title "queue"
set ylabel "table size (pixels filled)"
plot "fig4_1.csv" using 1:3 every ::1 with lines lw 2 lc 3 title "table"
unset multiplot

# ---- figure 4.2: log-log iterations and time over pixel count
load "fig4_2_fit.gp"
set output "fig4_2.png"
set logscale xy
set xlabel "pixel count"
set ylabel "iterations"
set key top left
set title sprintf("Figure 4.2: iterations vs pixel count; fitted slopes: paper %.3f (pops), backtrace %.3f (samples); paper reports 1.12", slope_iter_paper, slope_iter_backtrace) font ",10"
plot "fig4_2_iter.csv" using ($4):(strcol(1) eq "paper" ? $6 : 1/0) with points pt 7 title "paper: queue pops", \
     "fig4_2_iter.csv" using ($4):(strcol(1) eq "paper" ? $7 : 1/0) with points pt 6 title "paper: samples", \
     "fig4_2_iter.csv" using ($4):(strcol(1) eq "backtrace" ? $7 : 1/0) with points pt 5 title "backtrace: samples"

set output "fig4_2_time.png"
set ylabel "frame time (ms)"
set termoption noenhanced
set title "Frame time vs pixel count, every method (figure 4.3 scene; *_aimed: aimed at 0,-3,0)" font ",11"
methods = system("awk -F, 'NR>2 && !seen[$1]++ {printf \"%s \", $1}' fig4_2_time.csv")
plot for [m in methods] "fig4_2_time.csv" using ($4):(strcol(1) eq m ? $5 : 1/0) with linespoints lw 2 title sprintf("%s (slope %.3f)", m, value("slope_time_".m))
unset logscale
unset title

# ---- section 4 statistics over nine values of h
load "stats_h.gp"
set output "stats_h.png"
set xlabel "pixel size h (l_f = 1)"
set ylabel "fraction"
set yrange [0:1.05]
set key bottom right
set title sprintf("Section 4: queue peak at %.0f%% +/- %.0f%% of pops (paper 17 +/- 3); %.0f%% +/- %.1f%% stored by then (paper 95 +/- 2)", 100*peak_mean, 100*peak_sd, 100*stored_mean, 100*stored_sd) font ",10"
plot "stats_h.csv" using 1:6 with linespoints lw 2 pt 7 title "ours: peak pop / all pops", \
     "stats_h.csv" using 1:9 with linespoints lw 2 pt 5 title "ours: stored by the peak", \
     0.17 with lines dt 2 lc 1 title "paper: 17%", \
     0.95 with lines dt 2 lc 2 title "paper: 95%"
