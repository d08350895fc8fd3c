; scara_mailbox.il - the PC/PLC mailbox for the SCARA cell on a Delta DVP28SV11T2 (DVP-SV2).
; Instruction list for WPLSoft / ISPSoft. Lines starting with ';' are comments for the reader.
; Every device used here is listed in hil/plc/registers.py (tests/test_plc_program.py checks it).
; Mailbox version 3. Axes z, j1, j2, j3 on CH0-CH3 (Y0/Y1, Y2/Y3, Y4/Y5, Y6/Y7).
;
; Status words (PLC writes): D100 version, D101 PLC heartbeat, D102 fault, D103 ack_seq,
; D104 done_seq, D105 cmd_result, D106 running_seq, D107 segment_index, D108 io, D109 queued_seq,
; D110-D117 position (32-bit x 4), D118-D121 axis_state, D122-D125 axis_error,
; D126-D127 belt_count (32-bit: the belt encoder's high-speed counter C251, A/B phase on X0/X1),
; D128-D129 start_count (32-bit: C251 on the scan the last chunk started from rest).
; Command words (PC writes): D130 pc_heartbeat, D131 heartbeat_timeout_ms, D132 segment_ms,
; D133 cmd_code, D134 cmd_arg, D135 cmd_count, D136 cmd_flags (START: bit 0 more chunks follow, bit 1
; start at belt count, bit 2 valve off / bit 3 valve on as the chunk starts), D137-D144 cmd_position,
; D145 cmd_seq (written last: a change makes the program act); D98-D99 cmd_start_count (32-bit,
; written before a START flagged "at belt count": the chunk starts once C251 - D98 >= 0).
; Segment banks: bank 0 D4100-D6979, bank 1 D7100-D9979; 180 segments of 16 words:
; per axis count (32-bit) then frequency in Hz (32-bit). E0 indexes a bank relative to D4100.
; Compare contacts are signed: a word the PC writes is checked for negative values (0x8000-0xFFFF) too.
; Timers: T246/T247 are the SV2's 1 ms accumulative timers (T250-T255 count in 100 ms).
;
; ================================================================ power-up
LD M1002
ZRST D101 D145
ZRST D98 D99
ZRST D300 D383
ZRST M200 M233
RST Y10
MOV K3 D100
; COM2 (RS-485): Modbus RTU, 115200 baud, 8 data bits, even parity, 1 stop bit, station 1
MOV HC7 D1120
SET M1120
SET M1143
MOV K1 D1121
; shortest acceleration/deceleration for DDRVI: every segment is its own constant-frequency train
MOV K0 D1343
MOV K0 D1353
MOV K0 D1381
MOV K0 D1382
; A/B phase counters count every edge of both phases (x4): the encoder's quadrature counts
MOV K4 D1022
;
; ================================================================ E-stop circuit (X11 open)
; The hard-wired E-stop already cut the drives; stop the pulse trains and forget the positions.
LDI X11
AND= D102 K0
MOV K2 D102
LDI X11
ZRST M210 M213
MOV K0 D107
ZRST M200 M201
RST M203
RST M205
RST M206
RST M204
RST M208
SET M202
MOV K0 D106
MOV K0 D109
;
; ================================================================ heartbeats and watchdog
LD M1000
INC D101
LD<> D130 D301
MOV D130 D301
RST T247
LD M1000
TMR T247 K32767
; a watchdog time of 32768 ms or more (negative as a signed word) times the longest the timer counts
LD> D131 K0
AND>= T247 D131
LD< D131 K0
AND>= T247 K32767
ORB
AND= D102 K0
MOV K1 D102
SET M202
; any fault while a chunk runs: ramp down at the next segment boundary, and drop a queued chunk
LD M202
AND M200
ANI M201
SET M206
RST M203
MOV K0 D109
; a chunk still waiting for its start count has sent nothing: the fault ends it at once
LD M202
AND M208
CALL P28
;
; ================================================================ commands
; a command runs once, when its sequence number is newer than the last one acted on (ahead by
; 1..32767 modulo 65536; 0 is never a command): a stale or repeated number is ignored
LD M1000
MOV D145 D320
MOV K0 D321
MOV D300 D322
MOV K0 D323
DSUB D320 D322 D324
DLD> D324 K0
DAND< D324 K32768
DLD< D324 K-32768
ORB
AND<> D145 K0
ANI M207
CALL P1
LD M207
CALL P16
;
; ================================================================ segment engine
; a chunk waiting for its start count starts (all four trains on this scan) on the first scan where
; C251 - target >= 0, a signed 32-bit difference: right across the counter's wrap
LD M208
DSUB C251 D380 D382
DLD>= D382 K0
AND M208
CALL P34
; load the next segment and start all four trains: one scan after the boundary turned the drives
; off, so that every DDRVI sees its drive contact go OFF and ON again
LD M205
CALL P20
LD M1029
ORI M210
OUT M230
LD M1030
ORI M211
OUT M231
LD M1036
ORI M212
OUT M232
LD M1037
ORI M213
OUT M233
LD M200
ANI M208
TMR T246 K32767
; a boundary: the segment time is up and every axis has sent its pulses
LD M200
ANI M208
AND>= T246 D310
AND M230
AND M231
AND M232
AND M233
ANI M205
CALL P21
;
; ================================================================ pulse outputs
LD M210
DDRVI D340 D370 Y0 Y1
LD M211
DDRVI D342 D372 Y2 Y3
LD M212
DDRVI D344 D374 Y4 Y5
LD M213
DDRVI D346 D376 Y6 Y7
;
; ================================================================ belt encoder
; C251 counts the encoder on X0 (A) / X1 (B) in hardware, up while A leads B, whatever the scan;
; the set value is never reached (a 32-bit ring counter), the copy goes out with the status block
LD M1000
DCNT C251 K2147483647
DMOV C251 D126
;
; ================================================================ status mirror
LD M1000
DMOV D1030 D110
DMOV D1336 D112
DMOV D1338 D114
DMOV D1340 D116
LD Y10
OUT M220
LD X10
OUT M221
LD X11
OUT M222
LD M203
OUT M223
LD M208
OUT M224
LD M1000
MOV K2M220 D108
; axis state: 0 Disabled, 1 Standstill, 2 DiscreteMotion, 3 Stopping, 4 ErrorStop
LD M1000
MOV K0 D318
LD M204
MOV K1 D318
LD M200
MOV K2 D318
LD M201
OR M206
MOV K3 D318
LD M202
ANI M200
MOV K4 D318
LD M1000
MOV D318 D118
MOV D318 D119
MOV D318 D120
MOV D318 D121
MOV D102 D122
MOV D102 D123
MOV D102 D124
MOV D102 D125
FEND
;
; ================================================================ P1: command dispatch
P1
LD M1000
MOV D145 D300
MOV K1 D319
LD= D133 K1
CALL P11
LD= D133 K2
CALL P12
LD= D133 K3
CALL P13
LD= D133 K4
CALL P14
LD= D133 K5
CALL P15
; the command words are used up: writing only D145 again runs nothing (UNKNOWN_COMMAND)
LD M1000
MOV K0 D133
; the result and the acknowledgement (a START being checked is answered by P10)
LDI M207
MOV D319 D105
MOV D300 D103
SRET
;
; ================================================================ P11: START
; The words and the axes' state are checked at once; then the table, two (count, frequency) pairs
; at a time by P16 (M207 on), and P10 answers and starts or queues the chunk. With the axes at rest
; the whole table is checked in this scan (nothing is being timed). While a chunk runs, two pairs
; are checked per scan (a queued START is answered within 2 x count scans), so that no scan runs
; long enough to delay the running chunk's segment boundaries.
P11
LD M1000
MOV K2 D319
LD< D134 K0
OR> D134 K1
OR< D135 K1
OR> D135 K180
OR< D136 K0
OR> D136 K11
OR< D132 K1
OR> D132 K100
CJ P19
; D348 the valve action (0 none, 1 off, 2 on: flag bits 2-3), D349 the motion flags (bits 0-1)
LD M1000
DIV D136 K4 D348
LD M1000
MOV K3 D319
LD M202
OR M201
OR M206
ORI M204
CJ P19
LD M200
AND M203
MOV K4 D319
CJ P19
; the bank's first D register: 4100 + 3000 x bank; a queued chunk needs the other bank and the same segment
; time; a START at a belt count may queue behind a running chunk, not behind one waiting for its own count
; (there is one target word, D380)
LD M1000
MUL D134 K3000 D320
ADD D320 K4100 D332
MOV K2 D319
LD M200
AND= D332 D303
LD M200
AND<> D132 D312
ORB
LD M208
AND>= D349 K2
ORB
CJ P19
; window constants for this segment time: 9 x ms, 9 x ms - 1, 180 x ms (the pulse window is 0.9)
LD M1000
MUL D132 K9 D334
DSUB D334 K1 D336
MUL D132 K180 D338
; the table check: D316 the next pair (from D4100), D317 the pairs of pairs left, D333 the count;
; the flags and the start position are kept in the queue's words (nothing is queued while a START
; is checked), so that command words written meanwhile change nothing
MOV K0 D319
SUB D332 K4100 D316
ADD D135 D135 D317
MOV D135 D333
MOV D349 D309
MOV D348 D358
DMOV D137 D360
DMOV D139 D362
DMOV D141 D364
DMOV D143 D366
SET M207
; the start count of a START flagged "at belt count" (no chunk waits for its own while one is checked)
LD>= D349 K2
DMOV D98 D380
LD M200
CJ P19
LD M1000
FOR D317
LD M207
CALL P16
NEXT
P19
SRET
;
; ================================================================ P16: check two pairs of the START's table
P16
LD M1000
MOV D316 E0
FOR K2
CALL P18
LD M1000
ADD E0 K4 E0
NEXT
MOV E0 D316
DEC D317
LD<> D319 K0
OR<= D317 K0
CALL P10
SRET
;
; ================================================================ P10: the START's table is checked: answer it
; The state may have changed while the table was checked: the checks of P11 again, then the table's result.
P10
LD M1000
RST M207
MOV D319 D326
MOV K3 D319
LD M202
OR M201
OR M206
ORI M204
CJ P9
LD M200
AND M203
MOV K4 D319
CJ P9
LD M1000
MOV K2 D319
LD M200
AND= D332 D303
LD M200
AND<> D132 D312
ORB
CJ P9
LD M1000
MOV D326 D319
LD<> D319 K0
CJ P9
; a chunk is running: queue this one behind it
LD M200
MOV D332 D307
MOV D333 D308
MOV D300 D109
SET M203
CJ P9
; standstill: the axes must be where the table starts (the channels' own counters, as for a queued chunk)
DLD<> D360 D1030
DOR<> D362 D1336
DOR<> D364 D1338
DOR<> D366 D1340
MOV K5 D319
CJ P9
; start now: every axis on this scan; a chunk flagged "at belt count" waits for it instead (P34 starts it)
LD M1000
MOV D332 D303
MOV D333 D304
MOV D309 D305
MOV D358 D359
MOV D300 D106
MOV D132 D312
MOV K0 D107
RST T246
SET M200
LD>= D309 K2
SUB D309 K2 D305
SET M208
LD< D309 K2
DMOV C251 D128
CALL P35
CALL P20
P9
LD M1000
MOV D319 D105
MOV D300 D103
SRET
;
; ================================================================ P18: check one pair at D4100E0 (result 6 = BAD_TABLE)
P18
LD M1000
DMOV D4100E0 D320
DMOV D4102E0 D322
DABS D320
DLD> D322 K200000
DOR< D322 K0
DOR> D320 D338
; -2147483648 has no absolute value
DOR< D320 K0
MOV K6 D319
CJ P17
DLD= D320 K0
DAND<> D322 K0
DLD<> D320 K0
DAND= D322 K0
ORB
MOV K6 D319
CJ P17
; frequency x 9 x ms must reach |count| x 10000 (the train fits 0.9 of the segment)
LD M1000
DMUL D322 D334 D324
DMUL D320 K10000 D328
DLD< D324 D328
MOV K6 D319
P17
SRET
;
; ================================================================ P12: STOP
P12
LD M200
ANI M201
SET M206
RST M203
MOV K0 D109
; a chunk still waiting for its start count has sent nothing: it ends at once
LD M208
CALL P28
LD M1000
MOV K0 D319
SRET
;
; ================================================================ P13: RESET
P13
LD M1000
MOV K3 D319
LDI M200
AND X11
MOV K0 D319
MOV K0 D102
RST M202
RST T247
SRET
;
; ================================================================ P14: SET_POSITION
P14
LD M1000
MOV K3 D319
LD M200
OR M202
CJ P49
LD M1000
DMOV D137 D1030
DMOV D139 D1336
DMOV D141 D1338
DMOV D143 D1340
SET M204
MOV K0 D319
P49
SRET
;
; ================================================================ P15: VALVE
P15
LD M1000
MOV K2 D319
LD= D134 K0
RST Y10
MOV K0 D319
LD= D134 K1
SET Y10
MOV K0 D319
SRET
;
; ================================================================ P20: load segment D107, set its boundary, drives on
P20
LD M1000
RST M205
LDI M201
CALL P33
LD M1000
ADD D107 K1 D320
MUL D320 D312 D310
DLD<> D340 K0
SET M210
DLD<> D342 K0
SET M211
DLD<> D344 K0
SET M212
DLD<> D346 K0
SET M213
SRET
;
; ================================================================ P33: segment D107 of the running bank into D340/D370
P33
LD M1000
MUL D107 K16 D320
ADD D320 D303 D320
SUB D320 K4100 E0
DMOV D4100E0 D340
DMOV D4102E0 D370
DMOV D4104E0 D342
DMOV D4106E0 D372
DMOV D4108E0 D344
DMOV D4110E0 D374
DMOV D4112E0 D346
DMOV D4114E0 D376
SRET
;
; ================================================================ P21: a segment boundary
P21
LD M1000
ZRST M210 M213
INC D107
LD M201
CJ P24
LD M206
CJ P25
LD< D107 D304
SET M205
CJ P29
; the chunk ran to its end
LD M1000
MOV D106 D104
LD M203
CJ P26
LD= D305 K1
CJ P27
LD M1000
CALL P28
CJ P29
; -- next step of a stop ramp: count = base x (K - j) / K, K = 10
P24
LD M1000
DDEC D314
DLD<= D314 K0
CALL P28
CJ P29
LD M1000
CALL P30
; a ramp step with nothing left to send ends the stop
DLD= D340 K0
DAND= D342 K0
DAND= D344 K0
DAND= D346 K0
CALL P28
CJ P29
LD M1000
SET M205
CJ P29
; -- begin a stop ramp from the counts of the segment that just ended
P25
LD M1000
RST M206
RST M203
MOV K0 D106
MOV K0 D109
SET M201
DMOV K10 D314
DMOV D340 D350
DMOV D342 D352
DMOV D344 D354
DMOV D346 D356
MOV K0 D107
; the ramp's clock starts at the boundary just passed (a late scan never shifts the schedule)
SUB T246 D310 T246
CJ P24
; -- switch to the queued chunk if the axes are where it starts
P26
LD M1000
RST M203
DLD<> D360 D1030
DOR<> D362 D1336
DOR<> D364 D1338
DOR<> D366 D1340
CJ P32
LD M1000
MOV D307 D303
MOV D308 D304
MOV D309 D305
MOV D358 D359
MOV D109 D106
MOV K0 D109
MOV K0 D107
; a chunk flagged "at belt count" waits for its count from this boundary on (P34 starts it)
LD>= D309 K2
SUB D309 K2 D305
SET M208
; else it starts on the boundary just passed: its clock too (a late scan never shifts the schedule)
LD< D309 K2
CALL P35
SUB T246 D310 T246
SET M205
LD M1000
CJ P29
P32
LD= D102 K0
MOV K4 D102
LD M1000
SET M202
CJ P25
; -- a chunk flagged "continues" ended with nothing queued: underrun
P27
LD= D102 K0
MOV K3 D102
LD M1000
SET M202
CJ P25
P29
SRET
;
; ================================================================ P28: motion over
P28
LD M1000
ZRST M200 M201
RST M208
RST M203
RST M206
MOV K0 D106
MOV K0 D107
MOV K0 D109
SRET
;
; ================================================================ P34: the start count is reached: start the waiting chunk
P34
LD M1000
RST M208
RST T246
DMOV C251 D128
CALL P35
CALL P20
SRET
;
; ================================================================ P35: a chunk starts: its valve action
; on the scan its first segment starts (a queued chunk: on the boundary it takes over at), so the valve
; switches at a planned instant of the motion, with no command at the boundary
P35
LD= D359 K1
RST Y10
LD= D359 K2
SET Y10
SRET
;
; ================================================================ P30: ramp counts and frequencies into D340/D370
P30
LD M1000
MOV K0 E1
FOR K4
LD M1000
DMUL D350E1 D314 D320
DDIV D320 K10 D324
DMOV D324 D340E1
DMOV D324 D328
DABS D328
DMUL D328 K10000 D320
DADD D320 D336 D320
DDIV D320 D334 D324
DMOV D324 D370E1
ADD E1 K2 E1
NEXT
SRET
END
