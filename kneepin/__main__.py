from kneepin.cli import main

raise SystemExit(main())
