from opl.cli import main

raise SystemExit(main())
