from rdv_mav.cli import main

raise SystemExit(main())
