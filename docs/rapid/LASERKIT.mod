MODULE LASERKIT
    !==========================================================================
    ! laserkit pickcell - robot side of the PC link over RS-232.
    !
    ! Protocol: docs/abb_link.md. One ASCII line per message, at most 80 bytes:
    !     $<seq>,<VERB>[,<arg>...]*<CRC>\0A
    ! CRC = CRC-16/CCITT-FALSE of the characters between "$" and "*", as four
    ! upper-case hex digits. Commands: HELLO, PING, STATUS, MOVE, GOTO.
    ! Answers: ACK (data received intact), then DONE or ERR; NAK for a frame
    ! that fails its checksum. A command whose sequence number equals the
    ! last one executed is re-acknowledged and re-reported, never re-executed.
    !
    ! UNTESTED ON A CONTROLLER. Written from the RAPID reference manual; the
    ! same logic runs, tested, in laserkit.sim.abb_controller.ControllerCore.
    ! Try it in RobotStudio (virtual controller) before the real robot, at
    ! reduced speed, with the robot's own safety limits in place.
    !==========================================================================

    ! ---------------------------------------------------------- configuration
    ! Serial channel as configured in SIO.cfg (see docs/rapid/README.md).
    CONST string COM_PORT := "COM1:";
    CONST num PROTO := 1;
    ! ReadStr time limit, s: the loop simply reads again.
    CONST num READ_TIME := 5;
    ! For the motion-time estimate sent in ACK (IRB 140: 2.5 m/s, 20 m/s^2).
    CONST num VMAX := 2500;
    CONST num ACC := 20000;
    CONST num SETTLE := 0.05;
    ! Largest speed the protocol carries, mm/s.
    CONST num VLIMIT := 5000;

    ! The gripper: TCP 150 mm below the flange on the tool axis, 0.8 kg.
    ! ASSUMPTION: measure the real gripper and correct.
    PERS tooldata tGripper := [TRUE,[[0,0,150],[1,0,0,0]],[0.8,[0,0,60],[1,0,0,0],0,0,0]];

    ! Named targets for GOTO, tool pointing down (quaternion of OrientZYX(0,0,180)).
    ! ASSUMED cell layout: teach both on the real cell (keep the names).
    CONST robtarget pHome := [[450,0,500],[0,1,0,0],[0,0,0,0],[9E9,9E9,9E9,9E9,9E9,9E9]];
    CONST robtarget pPlace := [[0,500,250],[0,1,0,0],[1,0,0,0],[9E9,9E9,9E9,9E9,9E9,9E9]];

    ! ---------------------------------------------------------- state
    VAR iodev ch;
    VAR string session := "";
    VAR num lastSeq := 0;
    VAR num lastMoveSeq := 0;
    VAR string lastAck := "";
    VAR string lastFinal := "";
    VAR string curCrc := "";
    VAR num curSeq := 0;
    VAR string fld{10};
    VAR num nFld := 0;
    VAR clock clk;

    ! ---------------------------------------------------------- main loop
    PROC main()
        ConfJ\Off;
        ConfL\Off;
        SingArea\Wrist;
        OpenChannel;
        WHILE TRUE DO
            HandleLine ReadLine();
        ENDWHILE
    ENDPROC

    PROC OpenChannel()
        Open COM_PORT, ch\Bin;
    ERROR
        IF ERRNO = ERR_FILEOPEN THEN
            ! still open from an earlier run of the program
            Close ch;
            RETRY;
        ENDIF
    ENDPROC

    ! One ReadStr: up to the line feed or 80 characters; "" after READ_TIME s.
    FUNC string ReadLine()
        RETURN ReadStr(ch\Delim:="\0A"\Time:=READ_TIME);
    ERROR
        IF ERRNO = ERR_DEV_MAXTIME THEN
            RETURN "";
        ENDIF
        ! any other channel error: reopen the channel, nothing read this time
        Close ch;
        Open COM_PORT, ch\Bin;
        RETURN "";
    ENDFUNC

    ! ---------------------------------------------------------- one line
    PROC HandleLine(string line)
        VAR string s;
        VAR num len;
        VAR num start := 0;
        VAR num i;
        VAR string body;
        VAR string crcTxt;
        VAR num seq;
        VAR string seqStr;
        VAR string verb;
        VAR bool fresh := FALSE;

        s := line;
        len := StrLen(s);
        IF len > 0 THEN
            IF StrPart(s, len, 1) = "\0D" THEN
                len := len - 1;
                IF len > 0 THEN
                    s := StrPart(s, 1, len);
                ELSE
                    s := "";
                ENDIF
            ENDIF
        ENDIF
        IF len = 0 RETURN;

        ! the frame starts at the last "$" (line noise before it is skipped)
        FOR i FROM 1 TO len DO
            IF StrPart(s, i, 1) = "$" start := i;
        ENDFOR
        ! "*" must sit 4 characters before the end, after a non-empty body
        IF start = 0 OR len - 4 <= start + 1 THEN
            SendNak "FORMAT";
            RETURN;
        ENDIF
        IF StrPart(s, len - 4, 1) <> "*" THEN
            SendNak "FORMAT";
            RETURN;
        ENDIF
        body := StrPart(s, start + 1, len - 5 - start);
        crcTxt := StrMap(StrPart(s, len - 3, 4), STR_LOWER, STR_UPPER);
        curCrc := Crc16Hex(body);
        IF curCrc <> crcTxt THEN
            SendNak "CRC";
            RETURN;
        ENDIF

        Split body;
        IF nFld < 2 OR nFld > 10 THEN
            SendNak "FORMAT";
            RETURN;
        ENDIF
        IF NOT IsDigits(fld{1}, 5) THEN
            SendNak "FORMAT";
            RETURN;
        ENDIF
        IF NOT StrToVal(fld{1}, seq) THEN
            SendNak "FORMAT";
            RETURN;
        ENDIF
        IF seq < 1 OR seq > 99999 THEN
            SendNak "FORMAT";
            RETURN;
        ENDIF
        seqStr := NumToStr(seq, 0);
        verb := fld{2};

        ! a HELLO with another session forgets the executed sequence numbers
        IF verb = "HELLO" AND nFld = 3 THEN
            IF IsSession(fld{3}) AND fld{3} <> session THEN
                session := fld{3};
                lastSeq := 0;
                lastAck := "";
                lastFinal := "";
                fresh := TRUE;
            ENDIF
        ENDIF
        IF session = "" THEN
            SendFrame seqStr + ",ERR,NOSESSION";
            RETURN;
        ENDIF
        IF seq = lastSeq THEN
            ! a retransmission: acknowledge and report again, never execute again
            IF lastAck <> "" SendFrame lastAck;
            IF lastFinal <> "" SendFrame lastFinal;
            RETURN;
        ENDIF
        IF seq < lastSeq THEN
            ! a late copy of an older command: ignored
            RETURN;
        ENDIF
        lastSeq := seq;
        curSeq := seq;
        lastAck := seqStr + ",ACK," + curCrc + ",0.00";
        lastFinal := "";

        TEST verb
        CASE "HELLO":
            IF nFld <> 3 THEN
                Answer seqStr, "ERR,BADARG";
            ELSEIF NOT IsSession(fld{3}) THEN
                Answer seqStr, "ERR,BADARG";
            ELSEIF fresh THEN
                Answer seqStr, "DONE," + NumToStr(PROTO, 0) + ",NEW";
            ELSE
                Answer seqStr, "DONE," + NumToStr(PROTO, 0) + ",SAME";
            ENDIF
        CASE "PING":
            IF nFld <> 2 THEN
                Answer seqStr, "ERR,BADARG";
            ELSE
                Answer seqStr, "DONE,PONG";
            ENDIF
        CASE "STATUS":
            IF nFld <> 2 THEN
                Answer seqStr, "ERR,BADARG";
            ELSE
                Answer seqStr, "DONE," + PosText(CRobT(\Tool:=tGripper\WObj:=wobj0)) + "," + NumToStr(lastMoveSeq, 0);
            ENDIF
        CASE "MOVE":
            DoMove seqStr;
        CASE "GOTO":
            DoGoto seqStr;
        DEFAULT:
            Answer seqStr, "ERR,UNKNOWN";
        ENDTEST
    ENDPROC

    ! ---------------------------------------------------------- commands
    ! MOVE,<L|J>,<x>,<y>,<z>,<rz_deg>,<v>: TCP in the base frame (wobj0), mm;
    ! tool axis down, tool x at rz_deg about the vertical; TCP speed mm/s.
    PROC DoMove(string seqStr)
        VAR num x;
        VAR num y;
        VAR num z;
        VAR num rz;
        VAR num v;
        VAR bool ok;
        VAR robtarget p;

        IF nFld <> 8 THEN
            Answer seqStr, "ERR,BADARG";
            RETURN;
        ENDIF
        IF fld{3} <> "L" AND fld{3} <> "J" THEN
            Answer seqStr, "ERR,BADARG";
            RETURN;
        ENDIF
        ok := StrToVal(fld{4}, x);
        ok := ok AND StrToVal(fld{5}, y);
        ok := ok AND StrToVal(fld{6}, z);
        ok := ok AND StrToVal(fld{7}, rz);
        ok := ok AND StrToVal(fld{8}, v);
        IF NOT ok THEN
            Answer seqStr, "ERR,BADARG";
            RETURN;
        ENDIF
        IF Abs(rz) > 180 OR v <= 0 OR v > VLIMIT THEN
            Answer seqStr, "ERR,BADARG";
            RETURN;
        ENDIF
        ! start from the current pose: keeps its configuration and external axes
        p := CRobT(\Tool:=tGripper\WObj:=wobj0);
        p.trans := [x, y, z];
        p.rot := OrientZYX(rz, 0, 180);
        Go seqStr, p, v, fld{3} = "L";
    ENDPROC

    ! GOTO,<NAME>,<v>: a taught target, joint motion.
    PROC DoGoto(string seqStr)
        VAR num v;
        VAR robtarget p;

        IF nFld <> 4 THEN
            Answer seqStr, "ERR,BADARG";
            RETURN;
        ENDIF
        IF NOT StrToVal(fld{4}, v) THEN
            Answer seqStr, "ERR,BADARG";
            RETURN;
        ENDIF
        IF v <= 0 OR v > VLIMIT THEN
            Answer seqStr, "ERR,BADARG";
            RETURN;
        ENDIF
        TEST fld{3}
        CASE "HOME":
            p := pHome;
        CASE "PLACE":
            p := pPlace;
        DEFAULT:
            Answer seqStr, "ERR,NOTARGET";
            RETURN;
        ENDTEST
        Go seqStr, p, v, FALSE;
    ENDPROC

    ! Check the reach, acknowledge with the time estimate, move, report.
    PROC Go(string seqStr, robtarget p, num v, bool linear)
        VAR jointtarget jt;
        VAR bool reach := TRUE;
        VAR bool moving := FALSE;
        VAR num vv;
        VAR num dist;
        VAR num eta;
        VAR speeddata sp;

        jt := CalcJointT(p, tGripper\WObj:=wobj0);
        IF NOT reach THEN
            Answer seqStr, "ERR,UNREACHABLE";
            RETURN;
        ENDIF
        vv := Min(v, VMAX);
        dist := Distance(CPos(\Tool:=tGripper\WObj:=wobj0), p.trans);
        IF dist >= vv * vv / ACC THEN
            eta := dist / vv + vv / ACC;
        ELSE
            eta := 2 * Sqrt(dist / ACC);
        ENDIF
        eta := eta + SETTLE;
        lastAck := seqStr + ",ACK," + curCrc + "," + NumToStr(eta, 2);
        SendFrame lastAck;

        sp := [vv, 500, 5000, 1000];
        moving := TRUE;
        ClkReset clk;
        ClkStart clk;
        IF linear THEN
            MoveL p, sp, fine, tGripper\WObj:=wobj0;
        ELSE
            MoveJ p, sp, fine, tGripper\WObj:=wobj0;
        ENDIF
        ClkStop clk;
        lastMoveSeq := curSeq;
        lastFinal := seqStr + ",DONE," + NumToStr(ClkRead(clk), 3) + "," + PosText(CRobT(\Tool:=tGripper\WObj:=wobj0));
        SendFrame lastFinal;
    ERROR
        IF NOT moving AND (ERRNO = ERR_ROBLIMIT OR ERRNO = ERR_OUTSIDE_REACH) THEN
            ! from CalcJointT: outside the working range or an axis limit
            reach := FALSE;
            TRYNEXT;
        ENDIF
        ! the motion itself failed: report it, stay ready for the next command
        ClkStop clk;
        lastFinal := seqStr + ",ERR,MOTION";
        SendFrame lastFinal;
        RETURN;
    ENDPROC

    ! ---------------------------------------------------------- helpers
    ! Send the ACK of the current command and its final answer; remember both.
    PROC Answer(string seqStr, string rest)
        SendFrame lastAck;
        lastFinal := seqStr + "," + rest;
        SendFrame lastFinal;
    ENDPROC

    PROC SendFrame(string body)
        WriteStrBin ch, "$" + body + "*" + Crc16Hex(body) + "\0A";
    ENDPROC

    PROC SendNak(string reason)
        SendFrame "0,NAK," + reason;
    ENDPROC

    ! Cut body at commas into fld{1..nFld}; nFld = 11 means "too many".
    PROC Split(string body)
        VAR num pos := 1;
        VAR num comma;
        VAR string part;
        VAR bool done := FALSE;

        nFld := 0;
        WHILE NOT done DO
            nFld := nFld + 1;
            IF pos > StrLen(body) THEN
                part := "";
                done := TRUE;
            ELSE
                comma := StrFind(body, pos, ",");
                IF comma = pos THEN
                    part := "";
                ELSE
                    part := StrPart(body, pos, comma - pos);
                ENDIF
                IF comma > StrLen(body) done := TRUE;
                pos := comma + 1;
            ENDIF
            IF nFld <= 10 THEN
                fld{nFld} := part;
            ELSE
                done := TRUE;
            ENDIF
        ENDWHILE
    ENDPROC

    ! 1 to maxLen decimal digits.
    FUNC bool IsDigits(string s, num maxLen)
        IF StrLen(s) < 1 OR StrLen(s) > maxLen RETURN FALSE;
        RETURN StrFind(s, 1, STR_DIGIT\NotInSet) > StrLen(s);
    ENDFUNC

    ! A session token: 1 to 8 upper-case hex digits.
    FUNC bool IsSession(string s)
        IF StrLen(s) < 1 OR StrLen(s) > 8 RETURN FALSE;
        RETURN StrFind(s, 1, "0123456789ABCDEF"\NotInSet) > StrLen(s);
    ENDFUNC

    ! x,y,z (mm, 0.01) and the tool heading rz (deg, 0.01) of a robtarget.
    FUNC string PosText(robtarget p)
        RETURN NumToStr(p.trans.x, 2) + "," + NumToStr(p.trans.y, 2) + "," + NumToStr(p.trans.z, 2) + "," + NumToStr(EulerZYX(\Z, p.rot), 2);
    ENDFUNC

    ! CRC-16/CCITT-FALSE (poly 0x1021, init 0xFFFF) of s, four upper-case hex
    ! digits. "123456789" gives "29B1". Shifts by arithmetic, XOR by BitXOr.
    FUNC string Crc16Hex(string s)
        VAR byte hi := 255;
        VAR byte lo := 255;
        VAR byte c;
        VAR bool msb;
        VAR num i;
        VAR num k;

        FOR i FROM 1 TO StrLen(s) DO
            c := StrToByte(StrPart(s, i, 1)\Char);
            hi := BitXOr(hi, c);
            FOR k FROM 1 TO 8 DO
                msb := hi >= 128;
                hi := (hi MOD 128) * 2 + lo DIV 128;
                lo := (lo MOD 128) * 2;
                IF msb THEN
                    hi := BitXOr(hi, 16);
                    lo := BitXOr(lo, 33);
                ENDIF
            ENDFOR
        ENDFOR
        RETURN HexByte(hi) + HexByte(lo);
    ENDFUNC

    FUNC string HexByte(num b)
        CONST string HEX := "0123456789ABCDEF";
        RETURN StrPart(HEX, b DIV 16 + 1, 1) + StrPart(HEX, b MOD 16 + 1, 1);
    ENDFUNC
ENDMODULE
