# Budget measurement: SysTick calibration on a loop of known instruction count, then sp_infer
# on the golden vectors; prints key=value lines that codegen/budget.py parses.
APP_SRCS := main.c
APP_PARTS := KERNEL MODEL
