MODULE tiny_panel
    ! tiny_panel: 2 strokes, 5.780 s, written by opl export from the run of scene 'tiny panel'
    ! targets in wobj0 (the robot base frame): mm, quaternions scalar first, confdata [cf1,cf4,cf6,cfx]
    PERS tooldata tGun := [TRUE,[[-42.4264,0,242.4264],[0.923879533,0,-0.382683432,0]],[2.501,[-4.2579,0,132.2867],[1,0,0,0],0,0,0]];
    CONST speeddata vStroke1 := [200,500,5000,1000];
    CONST speeddata vStroke2 := [250,500,5000,1000];

    PROC main()
        ConfJ \On;
        ConfL \On;
        SetDO doGunOn, 0;
        Path1;
    ENDPROC

    PROC Path1()
        ! gun off: to stroke 1 (planned, 1.696 s)
        MoveAbsJ [[0,0,0,0,45,0],[9E+09,9E+09,9E+09,9E+09,9E+09,9E+09]] \NoEOffs, v1000, fine, tGun \WObj:=wobj0;
        MoveAbsJ [[-20.89913,10.0947,17.25623,101.61402,68.73419,-29.53857],[9E+09,9E+09,9E+09,9E+09,9E+09,9E+09]] \NoEOffs, vmax \T:=1.696, fine, tGun \WObj:=wobj0;
        ! stroke 1: patch 0 stroke 0, 200.0 mm at 200.0 mm/s, t = 1.696-2.696 s
        SetDO doGunOn, 1;
        MoveL [[1000,-100,909.6],[0.5,0.5,0.5,0.5],[-1,1,-1,0],[9E+09,9E+09,9E+09,9E+09,9E+09,9E+09]], vStroke1, z5, tGun \WObj:=wobj0;
        MoveL [[1000,-100,920],[0.5,0.5,0.5,0.5],[-1,1,-1,0],[9E+09,9E+09,9E+09,9E+09,9E+09,9E+09]], vStroke1, z5, tGun \WObj:=wobj0;
        MoveL [[1000,-100,929.6],[0.5,0.5,0.5,0.5],[-1,1,-1,0],[9E+09,9E+09,9E+09,9E+09,9E+09,9E+09]], vStroke1, z5, tGun \WObj:=wobj0;
        MoveL [[1000,-100,940],[0.5,0.5,0.5,0.5],[-1,1,-1,0],[9E+09,9E+09,9E+09,9E+09,9E+09,9E+09]], vStroke1, z5, tGun \WObj:=wobj0;
        MoveL [[1000,-100,949.6],[0.5,0.5,0.5,0.5],[-1,1,-1,0],[9E+09,9E+09,9E+09,9E+09,9E+09,9E+09]], vStroke1, z5, tGun \WObj:=wobj0;
        MoveL [[1000,-100,960],[0.5,0.5,0.5,0.5],[-1,1,-1,0],[9E+09,9E+09,9E+09,9E+09,9E+09,9E+09]], vStroke1, z5, tGun \WObj:=wobj0;
        MoveL [[1000,-100,969.6],[0.5,0.5,0.5,0.5],[-1,1,-1,0],[9E+09,9E+09,9E+09,9E+09,9E+09,9E+09]], vStroke1, z5, tGun \WObj:=wobj0;
        MoveL [[1000,-100,980],[0.5,0.5,0.5,0.5],[-1,1,-1,0],[9E+09,9E+09,9E+09,9E+09,9E+09,9E+09]], vStroke1, z5, tGun \WObj:=wobj0;
        MoveL [[1000,-100,989.6],[0.5,0.5,0.5,0.5],[-1,1,-1,0],[9E+09,9E+09,9E+09,9E+09,9E+09,9E+09]], vStroke1, z5, tGun \WObj:=wobj0;
        MoveL [[1000,-100,1000],[0.5,0.5,0.5,0.5],[-1,1,-1,0],[9E+09,9E+09,9E+09,9E+09,9E+09,9E+09]], vStroke1, z5, tGun \WObj:=wobj0;
        MoveL [[1000,-100,1009.6],[0.5,0.5,0.5,0.5],[-1,1,-1,0],[9E+09,9E+09,9E+09,9E+09,9E+09,9E+09]], vStroke1, z5, tGun \WObj:=wobj0;
        MoveL [[1000,-100,1020],[0.5,0.5,0.5,0.5],[-1,1,-1,0],[9E+09,9E+09,9E+09,9E+09,9E+09,9E+09]], vStroke1, z5, tGun \WObj:=wobj0;
        MoveL [[1000,-100,1029.6],[0.5,0.5,0.5,0.5],[-1,1,-1,0],[9E+09,9E+09,9E+09,9E+09,9E+09,9E+09]], vStroke1, z5, tGun \WObj:=wobj0;
        MoveL [[1000,-100,1040],[0.5,0.5,0.5,0.5],[-1,1,-1,0],[9E+09,9E+09,9E+09,9E+09,9E+09,9E+09]], vStroke1, z5, tGun \WObj:=wobj0;
        MoveL [[1000,-100,1049.6],[0.5,0.5,0.5,0.5],[-1,1,-1,0],[9E+09,9E+09,9E+09,9E+09,9E+09,9E+09]], vStroke1, z5, tGun \WObj:=wobj0;
        MoveL [[1000,-100,1060],[0.5,0.5,0.5,0.5],[-1,1,-1,0],[9E+09,9E+09,9E+09,9E+09,9E+09,9E+09]], vStroke1, z5, tGun \WObj:=wobj0;
        MoveL [[1000,-100,1069.6],[0.5,0.5,0.5,0.5],[-1,1,-1,0],[9E+09,9E+09,9E+09,9E+09,9E+09,9E+09]], vStroke1, z5, tGun \WObj:=wobj0;
        MoveL [[1000,-100,1080],[0.5,0.5,0.5,0.5],[-1,1,-1,0],[9E+09,9E+09,9E+09,9E+09,9E+09,9E+09]], vStroke1, z5, tGun \WObj:=wobj0;
        MoveL [[1000,-100,1089.6],[0.5,0.5,0.5,0.5],[-1,1,-1,0],[9E+09,9E+09,9E+09,9E+09,9E+09,9E+09]], vStroke1, z5, tGun \WObj:=wobj0;
        MoveL [[1000,-100,1100],[0.5,0.5,0.5,0.5],[-1,1,-1,0],[9E+09,9E+09,9E+09,9E+09,9E+09,9E+09]], vStroke1, fine, tGun \WObj:=wobj0;
        SetDO doGunOn, 0;
        ! gun off: to stroke 2 (planned, 0.240 s)
        MoveAbsJ [[-6.62273,1.13947,7.13619,96.50304,52.09369,-10.51101],[9E+09,9E+09,9E+09,9E+09,9E+09,9E+09]] \NoEOffs, vmax \T:=0.24, fine, tGun \WObj:=wobj0;
        ! stroke 2: patch 0 stroke 1, 200.0 mm at 250.0 mm/s, t = 2.936-3.936 s
        SetDO doGunOn, 1;
        MoveL [[1000,100,1090.4],[0.5,0.5,0.5,0.5],[-1,1,-1,0],[9E+09,9E+09,9E+09,9E+09,9E+09,9E+09]], vStroke2 \V:=200, z5, tGun \WObj:=wobj0;
        MoveL [[1000,100,1080],[0.5,0.5,0.5,0.5],[-1,1,-1,0],[9E+09,9E+09,9E+09,9E+09,9E+09,9E+09]], vStroke2 \V:=200, z5, tGun \WObj:=wobj0;
        MoveL [[1000,100,1070.4],[0.5,0.5,0.5,0.5],[-1,1,-1,0],[9E+09,9E+09,9E+09,9E+09,9E+09,9E+09]], vStroke2 \V:=200, z5, tGun \WObj:=wobj0;
        MoveL [[1000,100,1060],[0.5,0.5,0.5,0.5],[-1,1,-1,0],[9E+09,9E+09,9E+09,9E+09,9E+09,9E+09]], vStroke2 \V:=200, z5, tGun \WObj:=wobj0;
        MoveL [[1000,100,1050.4],[0.5,0.5,0.5,0.5],[-1,1,-1,0],[9E+09,9E+09,9E+09,9E+09,9E+09,9E+09]], vStroke2 \V:=200, z5, tGun \WObj:=wobj0;
        MoveL [[1000,100,1040],[0.5,0.5,0.5,0.5],[-1,1,-1,0],[9E+09,9E+09,9E+09,9E+09,9E+09,9E+09]], vStroke2 \V:=200, z5, tGun \WObj:=wobj0;
        MoveL [[1000,100,1030.4],[0.5,0.5,0.5,0.5],[-1,1,-1,0],[9E+09,9E+09,9E+09,9E+09,9E+09,9E+09]], vStroke2 \V:=200, z5, tGun \WObj:=wobj0;
        MoveL [[1000,100,1020],[0.5,0.5,0.5,0.5],[-1,1,-1,0],[9E+09,9E+09,9E+09,9E+09,9E+09,9E+09]], vStroke2 \V:=200, z5, tGun \WObj:=wobj0;
        MoveL [[1000,100,1010.4],[0.5,0.5,0.5,0.5],[-1,1,-1,0],[9E+09,9E+09,9E+09,9E+09,9E+09,9E+09]], vStroke2 \V:=200, z5, tGun \WObj:=wobj0;
        MoveL [[1000,100,1000],[0.5,0.5,0.5,0.5],[-1,1,-1,0],[9E+09,9E+09,9E+09,9E+09,9E+09,9E+09]], vStroke2 \V:=200, z5, tGun \WObj:=wobj0;
        MoveL [[1000,100,989.6],[0.5,0.5,0.5,0.5],[-1,1,-1,0],[9E+09,9E+09,9E+09,9E+09,9E+09,9E+09]], vStroke2 \V:=200, z5, tGun \WObj:=wobj0;
        MoveL [[1000,100,980],[0.5,0.5,0.5,0.5],[-1,1,-1,0],[9E+09,9E+09,9E+09,9E+09,9E+09,9E+09]], vStroke2 \V:=200, z5, tGun \WObj:=wobj0;
        MoveL [[1000,100,970.4],[0.5,0.5,0.5,0.5],[-1,1,-1,0],[9E+09,9E+09,9E+09,9E+09,9E+09,9E+09]], vStroke2 \V:=200, z5, tGun \WObj:=wobj0;
        MoveL [[1000,100,960],[0.5,0.5,0.5,0.5],[-1,1,-1,0],[9E+09,9E+09,9E+09,9E+09,9E+09,9E+09]], vStroke2 \V:=200, z5, tGun \WObj:=wobj0;
        MoveL [[1000,100,950.4],[0.5,0.5,0.5,0.5],[-1,1,-1,0],[9E+09,9E+09,9E+09,9E+09,9E+09,9E+09]], vStroke2 \V:=200, z5, tGun \WObj:=wobj0;
        MoveL [[1000,100,940],[0.5,0.5,0.5,0.5],[-1,1,-1,0],[9E+09,9E+09,9E+09,9E+09,9E+09,9E+09]], vStroke2 \V:=200, z5, tGun \WObj:=wobj0;
        MoveL [[1000,100,930.4],[0.5,0.5,0.5,0.5],[-1,1,-1,0],[9E+09,9E+09,9E+09,9E+09,9E+09,9E+09]], vStroke2 \V:=200, z5, tGun \WObj:=wobj0;
        MoveL [[1000,100,920],[0.5,0.5,0.5,0.5],[-1,1,-1,0],[9E+09,9E+09,9E+09,9E+09,9E+09,9E+09]], vStroke2 \V:=200, z5, tGun \WObj:=wobj0;
        MoveL [[1000,100,910.4],[0.5,0.5,0.5,0.5],[-1,1,-1,0],[9E+09,9E+09,9E+09,9E+09,9E+09,9E+09]], vStroke2 \V:=200, z5, tGun \WObj:=wobj0;
        MoveL [[1000,100,900],[0.5,0.5,0.5,0.5],[-1,1,-1,0],[9E+09,9E+09,9E+09,9E+09,9E+09,9E+09]], vStroke2 \V:=200, fine, tGun \WObj:=wobj0;
        SetDO doGunOn, 0;
        ! gun off: to the program's end (planned, 1.844 s)
        MoveAbsJ [[0,0,0,0,45,0],[9E+09,9E+09,9E+09,9E+09,9E+09,9E+09]] \NoEOffs, vmax \T:=1.844, fine, tGun \WObj:=wobj0;
    ENDPROC
ENDMODULE
