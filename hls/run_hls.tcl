# run_hls.tcl — Vitis HLS flow of the spikefuse kernels: C-simulation, synthesis, co-simulation.
#
#   cd hls && vitis_hls -f run_hls.tcl
#
# Environment (all optional):
#   SF_GEN    generation folder with sf_params.h and golden_*.txt   (default gen/default: 640x480)
#   SF_PART   FPGA part            (default xc7z035fbg676-1, see below)
#   SF_CLOCK  clock period in ns   (default 12, the paper's)
#   SF_STEPS  steps to run         (default "csim csynth cosim")
#   SF_TOPS   top functions        (default "spikefuse_epoch spikefuse_fusion_step"; one solution each)
#
# Part: the paper (Section 3.4) names "xc7z035-fbg767-1"; no Zynq-7035 comes in an FBG767
# package (they are FBG676, FFG676, FFG900), so the default is the FBG676 device at speed
# grade -1. Set SF_PART for another package.
#
# The testbench exits non-zero on any mismatch, so csim_design and cosim_design fail loudly.

proc env_or {name default} {
    if {[info exists ::env($name)] && $::env($name) ne ""} { return $::env($name) }
    return $default
}

set here  [file dirname [file normalize [info script]]]
set gen   [file normalize [env_or SF_GEN [file join $here gen default]]]
set part  [env_or SF_PART xc7z035fbg676-1]
set clock [env_or SF_CLOCK 12]
set steps [env_or SF_STEPS "csim csynth cosim"]
set tops  [env_or SF_TOPS "spikefuse_epoch spikefuse_fusion_step"]

set vectors [lsort [glob -nocomplain -directory $gen golden_*.txt]]
if {[llength $vectors] == 0} {
    puts "ERROR: no golden_*.txt in $gen (run: python export/to_hls.py --out $gen)"
    exit 2
}
set cflags "-I$gen -I[file join $here src] -std=c++14"

open_project -reset spikefuse_hls
add_files [file join $here src spikefuse_filter.cpp] -cflags $cflags
add_files [file join $here src spikefuse_fusion.cpp] -cflags $cflags
add_files -tb [file join $here tb tb_spikefuse.cpp] -cflags "$cflags -Wno-unknown-pragmas"

foreach top $tops {
    set_top $top
    open_solution -reset $top -flow_target vivado
    set_part $part
    create_clock -period $clock -name default
    if {[lsearch $steps csim] >= 0} {
        csim_design -argv [join $vectors " "]
    }
    if {[lsearch $steps csynth] >= 0} {
        csynth_design
    }
    if {[lsearch $steps cosim] >= 0} {
        cosim_design -argv [join $vectors " "]
    }
}
exit
